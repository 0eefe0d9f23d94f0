"""Material and option parameters packed into one float array for the kernels."""
import math

import numpy as np

# Indices into the packed parameter vector (see pack_params).
H, A_O, A_F, ZETA, MU, SIGMA_U, RHO, TOL_E, FRICTION_CAP, MODE, FP_RELAX, FP_MAXIT, \
    STRESS_FACTOR, BONDS_ALL, RESTRUCTURE = range(15)
# docs/model.md section 9 readings, appended so that the indices above keep their meaning; all
# zero = the literal rules. STRESS_DT, STRESS_AREA and RESTRUCTURE_WHEN are options of the
# default path's kernels (step.py, topology.py); CONTACTS = 1 is prestep.py.
RESTRUCTURE_WHEN, STRESS_DT, STRESS_AREA, CONTACTS, SIM_DT = range(15, 20)
NPARAM = 20

READING_CHOICES = {  # -var name -> its values, literal first (index = the value stored in p)
    "restructure": ("impact", "step"),
    "stress_dt": ("impact", "step"),
    "stress_area": ("bonds", "one"),
    "contacts": ("sequential", "prestep"),
}
READING_INDEX = {"restructure": RESTRUCTURE_WHEN, "stress_dt": STRESS_DT,
                 "stress_area": STRESS_AREA, "contacts": CONTACTS}


def pack_params(material, stress_factor=2.0, bonds_tested="pre-existing", readings=None,
                dt=0.0):
    """Material (lammps_agglom.impact.Material) -> float64 vector read by the kernels.
    readings: {-var name: value} of READING_CHOICES (missing = literal); dt: the time step,
    s (used by stress_dt=step)."""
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
    for name, value in (readings or {}).items():
        p[READING_INDEX[name]] = float(READING_CHOICES[name].index(value))
    p[SIM_DT] = dt
    return p


def literal_reading(p):
    """True when p asks for no reading option: the default path (step.py) applies."""
    return all(p[k] == 0.0 for k in READING_INDEX.values())
