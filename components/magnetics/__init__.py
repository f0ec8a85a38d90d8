"""Magnetic actuation tables: FE model (NGSolve), cross-check, ANSYS Maxwell import."""
