"""Robot design files (``magflex robot``): a template with its parameters, or a general body
of arms; the field program; an object; the environment.  Units are strings; every key is
checked (unknown keys are errors naming their path)::

    name = "gripper"

    [robot]
    template = "gripper"             # gripper | swimmer | transporter (or give [[robot.arms]])
    field = "0:100 mT:21"            # the quasi-static sweep: the program scaled to these fields
    time = "0 s"                     # the program's time at which it is scaled
    gap_floor = "0.05 R"

    [robot.parameters]               # the template's keywords (magflex.robots.templates)
    jaw_length = "3 mm"
    half_angle = "45 deg"

    [program]                        # magflex.fields.program.FieldProgram
    waveform = "constant"            # constant | square | sine | ramp | rotating | table
    B = "100 mT"
    direction = [1, 0, 0]
    gradient = "0.5 T/m"             # axial along gradient_axis (default: direction)

    [object]                         # optional: a rigid object (magflex.robots.objects)
    shape = "sphere"
    radius = "0.35 mm"
    center = ["2.3 mm", "0 mm", "0 mm"]
    friction = 0.5

    [environment]                    # the transporter's floor balance
    floor_friction = 0.5
    fluid_density = "1000 kg/m^3"

A general body replaces ``template`` by arms (arm frame: s from the root, y across)::

    [[robot.arms]]
    name = "upper"
    length = "3 mm"
    width = "0.6 mm"
    thickness = "0.5 mm"
    angle = "45 deg"
    root = ["0 mm", "0.5 mm"]
    row = { count = 4, gap = "1.0 R", radius = "180 um", side = "center", at = "1.6 mm" }
"""
from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np

from ..design.designfile import _wrap
from ..design.schema.kinds import (Bool, Ctx, Enum, Gap, Integer, Key, ListOf, Matrix, NONNEG,
                                   Number, POSITIVE, Quantity, Range, Sweep, Table, Text, Vector)
from ..design.schema.tables import MAGNETIC_MATERIAL, MATRIX_MATERIAL, SOLVER
from ..errors import DesignFileError, MagflexInputError
from ..fields.program import WAVEFORMS, FieldProgram
from .objects import SHAPES as OBJECT_SHAPES, RigidObject
from .templates import TEMPLATES, Robot, make

class Keywords(Table):
    """A table of keywords passed on to a constructor (which checks names and values)."""

    def check(self, v, path, ctx):
        if not isinstance(v, dict):
            self.fail(path, v)
        return dict(v)


LENGTH = Quantity("length")
POS_LENGTH = Quantity("length", POSITIVE)
ANGLE = Quantity("dimensionless", example="45 deg")

ROW = Table({
    "count": Key(Integer(Range(1, 10_000)), required=True, doc="number of spheres"),
    "gap": Key(Gap(POSITIVE), required=True, doc="surface gap"),
    "radius": Key(POS_LENGTH, default="180 um", doc="sphere radius"),
    "material": Key(MAGNETIC_MATERIAL, default="iron", doc="magnetic material"),
    "side": Key(Text(), default="center", doc='"center", "left" (+y), "right" (-y) or an offset '
                "with units (\"0.2 mm\")"),
    "at": Key(LENGTH, doc="arclength of the row's centre (default: mid-arm)"),
    "row_angle": Key(ANGLE, default=0.0, doc="the row's angle to the arm's axis"),
})

ARM = Table({
    "name": Key(Text(), doc="the arm's name (default arm<k>)"),
    "length": Key(POS_LENGTH, required=True, doc="arm length"),
    "width": Key(POS_LENGTH, required=True, doc="in-plane width"),
    "thickness": Key(POS_LENGTH, required=True, doc="thickness (z)"),
    "angle": Key(ANGLE, default=0.0, doc="axis angle from +x (counterclockwise)"),
    "root": Key(Vector(LENGTH, n=2, noun="point [x, y] (lengths)"), default=[0, 0], doc="root point"),
    "n_elements": Key(Integer(Range(4, 2000)), default=40, doc="rod elements"),
    "row": Key(ROW, required=True, doc="the arm's particle row"),
})

ROBOT = Table({
    "template": Key(Enum(TEMPLATES), doc="a template (or give arms)"),
    "parameters": Key(Keywords({}, noun="a table of the template's keywords"), doc="template keywords"),
    "arms": Key(ListOf(ARM, 1), doc="a general body: its arms"),
    "base": Key(ListOf(Vector(LENGTH, n=2, noun="point [x, y] (lengths)"), 3), doc="base outline"),
    "material": Key(MATRIX_MATERIAL, default="silicone", doc="matrix material"),
    "field": Key(Sweep(), default="0:100 mT:21", doc="quasi-static sweep of `magflex robot`"),
    "time": Key(Quantity("time", NONNEG), default="0 s", doc="program time of the sweep"),
    "gap_floor": Key(Gap(NONNEG), default="0.05 R", doc="contact distance between particle surfaces"),
    "axis": Key(Vector(Number(), n=2, nonzero=True), default=[1, 0], doc="robot axis (pull-out)"),
    "local_compliance": Key(Enum(("fem", "stokes", "none")), default="fem",
                            doc="the arms' local compliance (fem: calibrated by a 3D FEM per arm)"),
    "joints": Key(Enum(("calibrated", "rigid")), default="calibrated",
                  doc="the arms' roots: calibrated (elastic, by a 3D FEM of the body) or rigid"),
    "contact_stiffness": Key(Quantity("pressure", POSITIVE), doc="penalty per contact length "
                             "(N/m^2; default 100 E of the matrix)"),
})

MAGNET = Table({
    "shape": Key(Enum(("cylinder", "cuboid", "sphere", "loop")), required=True, doc="source shape"),
    "position": Key(Vector(LENGTH), default=[0, 0, 0], doc="centre"),
    "axis": Key(Vector(Number(), nonzero=True), default=[0, 0, 1], doc="polarization / loop normal"),
    "diameter": Key(POS_LENGTH, doc="cylinder, sphere, loop"),
    "height": Key(POS_LENGTH, doc="cylinder"),
    "size": Key(Vector(POS_LENGTH), doc="cuboid"),
    "polarization": Key(Quantity("magnetic_flux_density"), doc="J = mu0 M of a magnet"),
    "current": Key(Quantity("current"), doc="loop current"),
    "path": Key(Table({"t": Key(ListOf(Quantity("time")), required=True, doc="times"),
                       "position": Key(ListOf(Vector(LENGTH)), required=True, doc="positions")}),
                doc="a path in time"),
})

PROGRAM = Table({
    "waveform": Key(Enum(WAVEFORMS), default="constant", doc="waveform of the uniform part"),
    "B": Key(Quantity("magnetic_flux_density"), doc="amplitude"),
    "direction": Key(Vector(nonzero=True), default=[1, 0, 0], doc="direction"),
    "period": Key(Quantity("time", POSITIVE), doc="period (square, sine, rotating) or ramp time"),
    "duty": Key(Number(Range(0, 1, lo_open=True)), default=0.5, doc="square wave: on fraction"),
    "rise_time": Key(Quantity("time", NONNEG), default="0 s", doc="edge ramp time"),
    "phase": Key(Number(), default=0.0, doc="phase (rad) of sine and rotating"),
    "axis": Key(Vector(nonzero=True), default=[0, 0, 1], doc="rotation axis"),
    "table": Key(ListOf(Vector(Number(), n=4, noun="row [t, Bx, By, Bz] (s, T)")),
                 doc="rows (t, Bx, By, Bz) in s and T"),
    "gradient": Key(Quantity("field_gradient"), doc="axial gradient (T/m)"),
    "gradient_tensor": Key(Matrix(Quantity("field_gradient")), doc="3x3 gradient dB_i/dx_j (T/m)"),
    "gradient_axis": Key(Vector(nonzero=True), doc="axis of the axial gradient (default direction)"),
    "gradient_on": Key(Quantity("time", NONNEG), default="0 s", doc="when the gradient switches on"),
    "origin": Key(Vector(LENGTH), default=[0, 0, 0], doc="where the gradient term vanishes"),
    "magnets": Key(ListOf(MAGNET), doc="magpylib magnets and coils"),
})

OBJECT = Table({
    "name": Key(Text(), default="object", doc="name"),
    "shape": Key(Enum(OBJECT_SHAPES), required=True, doc="disc, sphere, cylinder (axis z) or box"),
    "center": Key(Vector(LENGTH), required=True, doc="centre (z ignored: in the robot's plane)"),
    "radius": Key(POS_LENGTH, doc="disc, sphere, cylinder"),
    "size": Key(Vector(POS_LENGTH), doc="box (x, y, z)"),
    "height": Key(POS_LENGTH, doc="cylinder or disc height (volume)"),
    "angle": Key(ANGLE, default=0.0, doc="box angle"),
    "mass": Key(Quantity("mass", POSITIVE), doc="mass (default density x volume)"),
    "density": Key(Quantity("density", POSITIVE), default="2000 kg/m^3", doc="density"),
    "friction": Key(Number(NONNEG), default=0.5, doc="Coulomb coefficient against the matrix"),
})

ENVIRONMENT = Table({
    "floor_friction": Key(Number(NONNEG), doc="static friction robot-floor (the same as friction)"),
    "friction": Key(Number(NONNEG), doc="static friction robot-floor (default 0.5)"),
    "friction_kinetic": Key(Number(NONNEG), doc="kinetic friction robot-floor (default: the static one)"),
    "v_stick": Key(Quantity("velocity", POSITIVE), default="1 um/s",
                   doc="regularisation speed of the floor's Coulomb friction (simulate)"),
    "floor": Key(Bool(), default=True, doc="a floor under the robot (simulate)"),
    "fluid_density": Key(Quantity("density", NONNEG), doc="fluid density (default: [fluid] density, "
                         "else 1000 kg/m^3)"),
    "gravity": Key(Bool(), default=True, doc="gravity on"),
})

FLUID = Table({
    "model": Key(Enum(("stokes", "quasi-steady", "none")), default="quasi-steady",
                 doc="fluid model of magflex simulate (magflex.robots.fluid)"),
    "viscosity": Key(Quantity("viscosity", POSITIVE), default="1 mPa s", doc="dynamic viscosity"),
    "density": Key(Quantity("density", POSITIVE), default="1000 kg/m^3", doc="fluid density"),
    "drag_coefficient": Key(Number(POSITIVE), default=2.0, doc="form drag of the arms (quasi-steady)"),
})

SIMULATION = Table({
    "cycles": Key(Integer(POSITIVE), default=2, doc="periods of the program simulated"),
    "duration": Key(Quantity("time", POSITIVE), doc="simulated time of a program without a period"),
    "free": Key(Bool(), default=True, doc="the base moves (false: held)"),
    "relaxation_time": Key(Quantity("time", NONNEG), default="0 s",
                           doc="Kelvin-Voigt relaxation time of the matrix"),
    "rtol": Key(Number(Range(0, 0.1, lo_open=True)), default=1e-4, doc="relative error per step"),
    "atol": Key(Quantity("length", POSITIVE), default="10 nm", doc="absolute error per step"),
    "frames_per_cycle": Key(Integer(POSITIVE), default=24, doc="animation / VTU frames per cycle"),
    "start": Key(Enum(("rest", "equilibrium")), default="rest",
                 doc="the state at t = 0: at rest, or the static equilibrium under the field at t = 0"),
})

SCHEMA = Table({
    "name": Key(Text(folder_name=True), doc="design name (the output folder)"),
    "description": Key(Text(), doc="free text"),
    "robot": Key(ROBOT, required=True, missing="missing table [robot]", doc="the body"),
    "program": Key(PROGRAM, doc="the field program"),
    "object": Key(OBJECT, doc="a rigid object"),
    "environment": Key(ENVIRONMENT, doc="floor and fluid"),
    "fluid": Key(FLUID, doc="the fluid of magflex simulate"),
    "simulation": Key(SIMULATION, doc="time integration of magflex simulate"),
    "solver": Key(SOLVER, doc="magnetic solver options"),
}, noun="a TOML table")


class RobotDesign:
    """A checked robot design file: ``robot`` (:class:`~magflex.robots.templates.Robot`),
    ``sweep`` (T), ``time`` (s), ``gap_floor``, ``solver``, ``environment`` (SI), ``raw``."""

    def __init__(self, raw, path=None):
        if not isinstance(raw, dict):
            raise DesignFileError("<file>", "must be a TOML table of sections")
        si = SCHEMA.check(raw, "", Ctx(None))
        self.raw, self.path = raw, path
        r = raw["robot"]
        if ("template" in r) == ("arms" in r):
            raise DesignFileError("robot", "give either template (with [robot.parameters]) or "
                                  "[[robot.arms]], not both and not neither")
        self.name = raw.get("name") or (Path(path).stem if path else r.get("template", "robot"))
        self.sweep = np.asarray(si["robot"].get("field", ROBOT.keys["field"].kind.check(
            ROBOT.keys["field"].default, "robot.field", None)), float)
        self.time = float(si["robot"].get("time", 0.0))
        self.gap_floor = r.get("gap_floor", "0.05 R")
        self.solver = dict(raw.get("solver", {}))
        self.fluid, self.floor, self.environment, self.simulation = _fluid_and_floor(si)
        obj = None
        if "object" in raw:
            with _wrap("object"):
                o = dict(raw["object"])
                obj = RigidObject(o.pop("shape"), o.pop("center"), **o)
        program = None
        if "program" in raw:
            with _wrap("program"):
                program = _program(raw["program"])
        material = r.get("material", "silicone")
        if "template" in r:
            params = dict(r.get("parameters", {}))
            allowed = set(template_keywords(r["template"]))
            bad = sorted(set(params) - allowed)
            if bad:
                raise DesignFileError(f"robot.parameters.{bad[0]}", f"unknown parameter of template "
                                      f"{r['template']!r}; expected one of {sorted(allowed)}")
            if obj is not None:
                if r["template"] == "transporter":
                    raise DesignFileError("object", "the transporter template places its own object "
                                          "(set robot.parameters.object_radius / object_at)")
                params["obj"] = obj
            with _wrap("robot.parameters"):
                robot = make(r["template"], **params)
        else:
            with _wrap("robot.arms"):
                robot = _general(r, obj)
        if program is not None:
            robot.program = program
        robot.check_sources()
        robot.material = material
        robot.name = self.name
        robot.axis = np.asarray(r.get("axis", [1, 0]), float) / np.linalg.norm(r.get("axis", [1, 0]))
        self.robot = robot
        self.rod_options = {"local_compliance": r.get("local_compliance", "fem"),
                            "joints": r.get("joints", "calibrated")}
        self.contact_stiffness = si["robot"].get("contact_stiffness")


def template_keywords(template: str) -> dict:
    """The keywords a template's ``[robot.parameters]`` may set, with their defaults (None
    when a keyword has none): the transporter's include the swimmer's."""
    from . import templates as tp

    def kw(f):
        return {k: (None if p.default is inspect.Parameter.empty else p.default)
                for k, p in inspect.signature(f).parameters.items()
                if k not in ("obj", "name", "kw") and p.kind is not p.VAR_KEYWORD}

    out = kw(getattr(tp, template))
    if template == "transporter":
        out = {**kw(tp.swimmer), **out}
    return out


def _fluid_and_floor(si):
    """(fluid: FluidModel, floor: FloorFriction or None, environment: SI dict with
    floor_friction, fluid_density, gravity, floor, simulation: SI dict) of a checked file."""
    from .floor import FloorFriction
    from .fluid import FluidModel

    env_in = dict(si.get("environment", {}))
    if "friction" in env_in and "floor_friction" in env_in:
        raise DesignFileError("environment.friction", "give friction or floor_friction (the same "
                              "coefficient), not both")
    mu_s = env_in.pop("friction", env_in.pop("floor_friction", 0.5))
    fl = si.get("fluid", {})
    model = fl.get("model", "quasi-steady")
    fluid = FluidModel(model, viscosity=fl.get("viscosity", 1e-3), density=fl.get("density", 1000.0),
                            drag_coefficient=fl.get("drag_coefficient", 2.0))
    rho_f = env_in.get("fluid_density", fl.get("density", 1000.0) if model != "none" else 1000.0)
    if "fluid_density" in env_in and "density" in fl and abs(env_in["fluid_density"] - fl["density"]) > 0:
        raise DesignFileError("environment.fluid_density", f"the [fluid] density ({fl['density']:g} "
                              f"kg/m^3) when both are given")
    env = {"floor_friction": mu_s, "fluid_density": rho_f, "gravity": env_in.get("gravity", True),
           "floor": env_in.get("floor", True)}
    if "friction_kinetic" in env_in:
        env["friction_kinetic"] = env_in["friction_kinetic"]
    with _wrap("environment"):
        floor = (FloorFriction(mu_s, env_in.get("friction_kinetic"), v_stick=env_in.get("v_stick", 1e-6))
                 if env["floor"] and env["gravity"] else None)
    sim = {"cycles": 2, "duration": None, "free": True, "relaxation_time": 0.0, "rtol": 1e-4,
           "atol": 1e-8, "frames_per_cycle": 24, "start": "rest"}
    sim.update(si.get("simulation", {}))
    return fluid, floor, env, sim


def _program(p):
    kw = {k: v for k, v in p.items() if k not in ("magnets", "gradient_tensor")}
    if "gradient_tensor" in p:
        if "gradient" in p:
            raise MagflexInputError("Input program.gradient_tensor must not be given with "
                                    "program.gradient (one gradient)")
        kw["gradient"] = p["gradient_tensor"]
    if "magnets" in p:
        from ..fields.sources import make_source

        kw["sources"] = [make_source(m, f"program.magnets[{i}]") for i, m in enumerate(p["magnets"])]
    return FieldProgram(**kw)


def _general(r, obj):
    from ..mechanics.rod.network import Arm

    arms = []
    for k, a in enumerate(r["arms"]):
        row = dict(a["row"])
        arms.append(Arm.with_row(a["length"], a["width"], a["thickness"], row.pop("count"), row.pop("gap"),
                                 angle=a.get("angle", 0.0), root=a.get("root", (0, 0)),
                                 n_elements=a.get("n_elements", 40), name=a.get("name", f"arm{k}"),
                                 **row))
    names = [a.name for a in arms]
    if len(set(names)) != len(names):
        raise MagflexInputError(f"Input robot.arms names must differ; instead received {names}")
    base = None if "base" not in r else np.array([[_len(v) for v in pt] for pt in r["base"]])
    return Robot("robot", arms, base, [obj] if obj is not None else [])


def _len(v):
    from ..units import to_si

    return float(to_si(v, "length", "robot.base"))


def load_robot(path) -> RobotDesign:
    """Read and check a robot design file."""
    from ..io.files import read_toml

    path, raw = read_toml(path, "design", DesignFileError)
    return RobotDesign(raw, path)
