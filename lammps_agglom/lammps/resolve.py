"""The one place the layer calls the engine's contact resolution (docs/model.md section 6).

`Resolver` picks, once per run, which kernel resolves a step's touching pairs: the default
path (engine/step.py contact_step), the same kernels with the §9 readings' options
(step.reading_contact_step), the different algorithm of `contacts prestep`
(engine/prestep.py) or the per-impact energy check (engine/energy_check.py). The layer sees only `Resolver.step` and `Resolver.warm_up`.
"""
from __future__ import annotations

import numpy as np

from ..engine import params as kparams
from ..engine import state as kstate
from ..engine.contacts import candidate_pairs, near_pairs, touching
from ..engine.exchange import apply_image_changes, fly
from ..engine.flight import kinetic_totals
from ..engine.step import ERR_BONDS_FULL, contact_step
from .lib import AgglomError

ENERGY_ROUNDOFF = 1e-12  # relative KE rise of one impact that counts as a rise, not round-off


class Resolver:
    """Contact resolution of one run. step() returns (nimp, P, ke, mt): the number of
    impacts and, when there were any, the totals kinetic_totals gives."""

    def __init__(self, run):
        self.run = run
        n = len(run.tables.rad)
        self.literal = kparams.literal_reading(run.params)
        self.ws = None
        if not self.literal:
            from ..engine.tables import empty_workspace
            self.ws = empty_workspace(n)
        self.prestep = run.params[kparams.CONTACTS] != 0.0
        self.mark = self.members = None
        if run.opts.check_energy:
            self.mark = np.zeros(n, dtype=np.bool_)
            self.members = np.empty(n, dtype=np.int64)

    def step(self, pairs):
        r = self.run
        t = r.tables
        ws = self.ws  # a docs/model.md section 9 reading: its workspace (None: literal)
        if ws is None and r.opts.check_energy:
            from ..engine.energy_check import resolve_checked
            m = touching(t, pairs, r.buf) if len(pairs) else 0
            code, nimp, P, ke, mt = 0, 0, None, None, None
            if m:
                code, nimp = resolve_checked(t, r.buf, m, r.params, r.broken, r.log,
                                             self.members, self.mark, r.energy,
                                             ENERGY_ROUNDOFF)
            if nimp:
                P, ke, mt = kinetic_totals(t)
        elif ws is None:
            code, nimp, m, P, ke, mt = contact_step(t, pairs, r.buf, r.params, r.broken,
                                                    r.log, 0)
        elif self.prestep:
            from ..engine.prestep import contact_step as prestep_contact_step
            code, nimp, m, P, ke, mt, nfall = prestep_contact_step(
                t, pairs, r.buf, r.params, r.broken, ws)
            r.fallbacks += nfall
        else:
            from ..engine.step import reading_contact_step
            code, nimp, m, P, ke, mt = reading_contact_step(
                t, pairs, r.buf, r.params, r.broken, r.log, 0, ws)
        if code == ERR_BONDS_FULL:
            raise AgglomError(f"a sphere reached -var max_bonds {r.opts.max_bonds} bonds; "
                              "raise -var max_bonds (polydisperse scenes need more)")
        return nimp, P, ke, mt

    def warm_up(self, x, tag, image):
        """Call the per-step kernels once on a two-sphere dummy before the run: numba loads
        their machine code from its cache at the first call (0.1-0.3 s together, measured),
        which would otherwise land in the first step, inside LAMMPS's loop time. The run's
        tables are not touched."""
        r = self.run
        t = r.tables
        d = kstate.empty_tables(2, t.bonds.shape[1], t.box)
        d.M[:], d.mass[:], d.rad[:], d.Ib[:] = 1.0, 1.0, 1e-9, 1.0
        if x is not None and tag is not None and image is not None:
            fly(d, 0.0, x, tag, image, 0)
            apply_image_changes(d, tag, image, 0)
        none = np.zeros((0, 2), dtype=np.int64)
        contact_step(d, none, none.copy(), r.params,
                     np.zeros(2, dtype=np.bool_), r.log, 0)
        near_pairs(d, none, 0.0, none.copy())
        candidate_pairs(np.array([[1.0, 2.0]]), 2)
