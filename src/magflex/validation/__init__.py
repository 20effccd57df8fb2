"""Validation-only references: independent models that the tests and benchmarks compare the
product solvers with (a COMSOL-like fully coupled FEM with an air domain, a dense dipole
oracle, dead-load and homogeneous FEM tests).  Product code never imports this package."""
