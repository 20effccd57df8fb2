"""The persistent calibration cache (magflex.io.cache): a rod calibration and a joints
calibration read back from disk are bit-identical to the computed ones; a disabled cache
writes nothing; a corrupt or stale record is recomputed and overwritten; another design
gets another key."""
import json

import numpy as np
import pytest

import magflex as mf
from magflex.io import cache
from magflex.mechanics.rod import calibration as rodcal
from magflex.mechanics.rod import joints as rodjoints
from magflex.mechanics.rod.network import Arm, RodNetwork

from conftest import R

pytest.importorskip("ngsolve")


def small_rod(gap="1.0 R"):
    """The 3-particle strip of conftest.small_rod_design, FEM-calibrated."""
    p = mf.Particles.row(3, gap=gap, radius=R, material="iron")
    return mf.RodModel(p, "2.2 mm", "0.6 mm", "0.5 mm", bc="free", n_elements=40,
                       local_compliance="fem")


def one_arm_network():
    arm = Arm.with_row(2.2e-3, 0.6e-3, 0.5e-3, 3, "1.0 R", R, side="center", angle=0.0,
                       root=(0.0, 0.0), n_elements=24)
    return RodNetwork([arm], local_compliance="stokes", joints="calibrated")


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """An empty disk cache in tmp_path/cache and empty in-memory caches (restored after)."""
    monkeypatch.setenv("MAGFLEX_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(rodcal, "_FEM_CACHE", {})
    monkeypatch.setattr(rodjoints, "_CACHE", {})
    return tmp_path / "cache"


def forget(monkeypatch):
    monkeypatch.setattr(rodcal, "_FEM_CACHE", {})
    monkeypatch.setattr(rodjoints, "_CACHE", {})


def no_solve(monkeypatch):
    def must_not_run(*a, **k):
        raise AssertionError("read from the disk cache: no 3D solve")
    monkeypatch.setattr(rodcal, "_calibrate", must_not_run)
    monkeypatch.setattr(rodjoints, "_calibrate", must_not_run)


def bits(a):
    return np.ascontiguousarray(np.asarray(a, float)).view(np.uint64)


@pytest.fixture(scope="module")
def computed(tmp_path_factory):
    """One real calibration of the small rod, shared by the tests here: (key, the cached
    tuple, its export, the rod, the disk cache folder it was written to)."""
    folder = tmp_path_factory.mktemp("cache-computed")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MAGFLEX_CACHE_DIR", str(folder))
        mp.setattr(rodcal, "_FEM_CACHE", {})
        rod = small_rod()
        key = rod.calibration_key
        return key, rodcal._FEM_CACHE[key], rodcal.export_calibration(key), rod, folder


def test_rod_calibration_round_trip_is_bit_identical(computed, monkeypatch):
    key, (fa, fb, M, info), exported, rod, folder = computed
    assert [p.name for p in folder.iterdir()] == [f"calibration-{key}.json"]
    monkeypatch.setenv("MAGFLEX_CACHE_DIR", str(folder))
    forget(monkeypatch)
    no_solve(monkeypatch)
    again = small_rod()                                   # from disk
    fa2, fb2, M2, info2 = rodcal._FEM_CACHE[key]
    assert (fa2, fb2) == (fa, fb) and M2.dtype == M.dtype and M2.shape == M.shape
    assert np.array_equal(bits(M2), bits(M))              # every bit, signs of zeros too
    assert info2 == info and again.calibration == rod.calibration
    assert np.array_equal(bits(info2["eigenvalues_m_per_N"]), bits(info["eigenvalues_m_per_N"]))
    assert rodcal.export_calibration(key) == exported
    # and so the models are the same to the bit
    q = rod.q0 + 1e-6 * np.sin(np.arange(rod.n))
    f, K = rod.internal(q)
    f2, K2 = again.internal(q)
    assert np.array_equal(bits(f2), bits(f)) and np.array_equal(bits(K2), bits(K))


def test_joints_calibration_round_trip_is_bit_identical(fresh, monkeypatch):
    net = one_arm_network()
    key = net.joints_key
    exported = rodjoints.export_joints(key)
    assert (fresh / f"joints-{key}.json").is_file()
    forget(monkeypatch)
    no_solve(monkeypatch)
    again = one_arm_network()
    assert again.joints_key == key
    assert np.array_equal(bits(again.joint_compliances), bits(net.joint_compliances))
    assert again.calibration["joints"] == net.calibration["joints"]
    assert rodjoints.export_joints(key) == exported


@pytest.mark.parametrize("off", ["off", "", "OFF"])
def test_disabled_cache_writes_nothing(off, computed, tmp_path, monkeypatch):
    key, result = computed[:2]
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("MAGFLEX_CACHE_DIR", off)
    assert cache.cache_dir() is None
    forget(monkeypatch)
    calls = []
    monkeypatch.setattr(rodcal, "_calibrate", lambda *a: calls.append(1) or result)
    small_rod()
    forget(monkeypatch)
    small_rod()
    assert len(calls) == 2                       # nothing kept between the two
    assert cache.save("calibration", key, {"key": key}) is None
    assert list(tmp_path.rglob("*")) == []


def test_default_location_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv("MAGFLEX_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_dir() == tmp_path / "xdg" / "magflex"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.cache_dir() == tmp_path / "home" / ".cache" / "magflex"


CORRUPT = {
    "truncated": lambda text: text[: len(text) // 2],
    "not utf-8": lambda text: b"\xff\xfe\x00garbage",
    "empty": lambda text: "",
    "a list": lambda text: "[1, 2, 3]",
    "no record": lambda text: json.dumps({"stamp": json.loads(text)["stamp"]}),
    "another format": lambda text: json.dumps(dict(json.loads(text), stamp=dict(
        json.loads(text)["stamp"], format=cache.FORMAT + 1))),
    "another key": lambda text: json.dumps(dict(json.loads(text), record=dict(
        json.loads(text)["record"], key="0" * 20))),
    "ragged M": lambda text: json.dumps(dict(json.loads(text), record=dict(
        json.loads(text)["record"], M=[[1.0, 2.0], [3.0]]))),
    "a string factor": lambda text: json.dumps(dict(json.loads(text), record=dict(
        json.loads(text)["record"], EA_factor_used="x"))),
    "no info": lambda text: json.dumps(dict(json.loads(text), record={
        k: v for k, v in json.loads(text)["record"].items() if k != "info"})),
}


@pytest.mark.parametrize("how", list(CORRUPT))
def test_corrupt_record_is_recomputed_and_overwritten(how, computed, fresh, monkeypatch):
    key, result, exported = computed[:3]
    calls = []
    monkeypatch.setattr(rodcal, "_calibrate", lambda *a: calls.append(1) or result)
    small_rod()
    path = fresh / f"calibration-{key}.json"
    good = path.read_text()
    bad = CORRUPT[how](good)
    (path.write_bytes if isinstance(bad, bytes) else path.write_text)(bad)
    forget(monkeypatch)
    small_rod()
    assert len(calls) == 2                       # the bad record was not used
    assert path.read_text() == good              # and was overwritten with the good one
    assert "0" * 20 not in rodcal._FEM_CACHE     # a record under another key is not loaded
    assert rodcal.export_calibration(key) == exported
    assert [p.name for p in fresh.iterdir()] == [path.name]   # no temporary file left


def test_unwritable_cache_folder_warns_and_runs(computed, tmp_path, monkeypatch):
    key, result = computed[:2]
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("MAGFLEX_CACHE_DIR", str(tmp_path / "file" / "cache"))   # under a file
    forget(monkeypatch)
    monkeypatch.setattr(rodcal, "_calibrate", lambda *a: result)
    monkeypatch.setattr(cache, "_warned", set())
    with pytest.warns(RuntimeWarning, match="cannot be written"):
        rod = small_rod()
    assert rod.calibration == result[3]


def test_another_design_gets_another_key(computed, fresh, monkeypatch):
    key, result = computed[:2]
    monkeypatch.setattr(rodcal, "_calibrate", lambda *a: result)
    a, b = small_rod(), small_rod(gap="1.2 R")
    assert a.calibration_key == key != b.calibration_key
    assert sorted(p.name for p in fresh.iterdir()) == sorted(
        f"calibration-{k}.json" for k in (a.calibration_key, b.calibration_key))
    assert small_rod(gap="1.0 R").calibration_key == key      # and the same design the same
