"""Mechanics of the matrix: hyperelastic laws and fits, and models that give the
elastic restoring force on the particles' rigid-body degrees of freedom."""
