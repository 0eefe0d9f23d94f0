"""Material and option parameters packed into one float array for the kernels."""
import math

import numpy as np

# Indices into the packed parameter vector (see pack_params).
H, A_O, A_F, ZETA, MU, SIGMA_U, RHO, TOL_E, FRICTION_CAP, MODE, FP_RELAX, FP_MAXIT, \
    STRESS_FACTOR, BONDS_ALL, RESTRUCTURE = range(15)
NPARAM = 15


def pack_params(material, stress_factor=2.0, bonds_tested="pre-existing"):
    """Material (lammps_agglom.impact.Material) -> float64 vector read by the kernels."""
    p = np.zeros(NPARAM)
    p[H], p[A_O], p[A_F], p[ZETA] = material.H, material.A_o, material.A_f, material.zeta
    p[MU], p[RHO], p[TOL_E] = material.mu, material.rho, material.tol_e
    p[SIGMA_U] = material.sigma_u if math.isfinite(material.sigma_u) else np.inf
    p[FRICTION_CAP] = 1.0 if material.friction_cap else 0.0
    p[MODE] = 0.0 if material.restitution == "exact" else 1.0
    p[FP_RELAX] = material.fixed_point_relaxation
    p[FP_MAXIT] = material.fixed_point_max_iter
    p[STRESS_FACTOR] = stress_factor
    p[BONDS_ALL] = 1.0 if bonds_tested == "all" else 0.0
    p[RESTRUCTURE] = 1.0 if math.isfinite(material.sigma_u) else 0.0
    return p
