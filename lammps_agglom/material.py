"""The material and model parameters of an impact (`Material`), and the Material of a run.

`Material` is the reference physics' parameter record (`lammps_agglom.impact.Material`, its
public name); the kernels read it packed (engine/params.py `pack_params`). Its fields that are
options of a run (H, A_o, A_f, zeta, mu, rho, tol_e, restitution) take their defaults and
their valid ranges from `RunOptions` (lammps_agglom/options.py), so that a value the reference
physics accepts is one a run accepts. `material_of(opts)` is the Material of a run's options,
which RunOptions has already checked.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Optional

import numpy as np

from .options import ao_below_af
from .options import default as _default
from .options import specs as _specs

RESTITUTION_METHODS = _specs()["restitution"].choices

# Material field -> the -var whose default and range it has (RunOptions)
OPTION_OF = {"H": "H", "A_o": "Ao", "A_f": "Af", "zeta": "zeta", "mu": "mu", "rho": "rho",
             "tol_e": "tol_e", "restitution": "restitution"}


def _invalid(name, value, rule):
    return ValueError(f"Material.{name} = {value!r} is invalid: {rule}")


@dataclass
class Material:
    """Material and model parameters; defaults are the paper's section 6 values.

    H       Vickers hardness [Pa]                          (eq. 6)
    A_o,A_f contact-area coefficients, 0 <= A_o < A_f [-] (eq. 7)
    zeta    impact-duration scale factor [-]               (eq. 8)
    mu      Coulomb friction coefficient [-]               (eq. 3)
    sigma_u ultimate bond strength [Pa]; None -> H/2 (Q_h = 1/2); math.inf: bonds never break
    rho     sphere density [kg/m^3]
    tol_e   tolerance of the paper's fixed-point iteration for e [-]
    restitution  'exact' (closed form, default) or 'fixed-point' (the paper's iteration)
    friction_cap cap mu so that friction never reverses the slip (docs/model.md section 4)
    fixed_point_relaxation  omega of e <- e + omega (g(e) - e); 1 is the paper's (undamped)
    fixed_point_max_iter    cap on the number of g evaluations
    """

    H: float = _default("H")
    A_o: float = _default("Ao")
    A_f: float = _default("Af")
    zeta: float = _default("zeta")
    mu: float = _default("mu")
    sigma_u: Optional[float] = None
    rho: float = _default("rho")
    tol_e: float = _default("tol_e")
    restitution: str = _default("restitution")
    friction_cap: bool = bool(_default("friction_cap"))
    # 0.25 < 2/(1 + max g') ~ 0.29 makes the relaxed map a contraction (factor <= 0.75) on
    # all of [0, 1] for every k with the default A_o, A_f; see docs/physics-core.md.
    fixed_point_relaxation: float = 0.25
    fixed_point_max_iter: int = 200

    def __post_init__(self):
        if self.sigma_u is None:
            object.__setattr__(self, "sigma_u", self.H / 2.0)
        self.validate()
        object.__setattr__(self, "_ready", True)

    def __setattr__(self, name, value):
        # Mutation stays allowed (others may tweak a field) but never leaves it non-physical.
        if getattr(self, "_ready", False) and name in {f.name for f in fields(self)}:
            old = getattr(self, name)
            object.__setattr__(self, name, value)
            try:
                self.validate()
            except ValueError:
                object.__setattr__(self, name, old)
                raise
        else:
            object.__setattr__(self, name, value)

    @property
    def Q_h(self) -> float:
        """Strength-to-hardness ratio sigma_u/H [-] (paper section 6)."""
        return self.sigma_u / self.H

    def validate(self) -> None:
        """Raise ValueError naming the first non-physical field and its valid range: the
        range of its -var (RunOptions) for the fields that are options, then 0 <= A_o < A_f,
        then the fields of the reference physics alone."""
        specs = _specs()
        for name, option in OPTION_OF.items():
            value = getattr(self, name)
            plain = value.item() if isinstance(value, np.generic) else value
            if not specs[option].ok(plain):
                raise _invalid(name, value, specs[option].must(plain))
        rule = ao_below_af(self.A_o, self.A_f, names=("A_o", "A_f"))
        if rule:
            raise _invalid("A_o", self.A_o, rule)
        if not (isinstance(self.sigma_u, (int, float, np.floating, np.integer))
                and self.sigma_u >= 0):
            raise _invalid("sigma_u", self.sigma_u, "must be >= 0 (Pa); math.inf means "
                                                     "bonds never break")
        if not isinstance(self.friction_cap, (bool, np.bool_)):
            raise _invalid("friction_cap", self.friction_cap, "must be True or False")
        w = self.fixed_point_relaxation
        if not (isinstance(w, (int, float, np.floating, np.integer)) and 0 < w <= 1):
            raise _invalid("fixed_point_relaxation", w, "must satisfy 0 < omega <= 1 "
                                                         "(dimensionless)")
        m = self.fixed_point_max_iter
        if not (isinstance(m, (int, np.integer)) and not isinstance(m, bool) and m >= 1):
            raise _invalid("fixed_point_max_iter", m, "must be an integer >= 1")


def material_of(opts):
    """The Material of a RunOptions (sigma_u = Qh H; Qh inf: bonds never break)."""
    return Material(H=opts.H, A_o=opts.Ao, A_f=opts.Af, zeta=opts.zeta, mu=opts.mu,
                    sigma_u=opts.Qh * opts.H if math.isfinite(opts.Qh) else math.inf,
                    rho=opts.rho, restitution=opts.restitution,
                    friction_cap=bool(opts.friction_cap), tol_e=opts.tol_e)
