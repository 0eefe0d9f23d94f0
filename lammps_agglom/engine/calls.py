"""The kernels the driver calls every step, given the tables behind one reference (TablesRef).

A call from Python unboxes every argument: the 35 arrays of a Tables namedtuple cost about
8 us a call (numba types and unboxes each field), a TablesRef about 1 us. Inside, each
kernel here unpacks the reference into a Tables again (tables.tables_of) and calls the kernel
of the same name with it, so that the hot loops read their arrays from registers: free flight
through the reference itself took 170 against 80 us at 10^4 (measured). The arithmetic is
the called kernel's, bit for bit; entry.py (Work.ref) is their one caller.
"""
import numpy as np

from .contacts import touching
from .exchange import apply_image_changes, fly
from .flight import kinetic_totals
from .islands import apply_shares, resolve_logged, resolve_own
from .jit import kernel
from .prestep import contact_step as prestep_contact_step
from .prestep import resolve_step as prestep_resolve_step
from .step import contact_step, reading_contact_step, resolve_step
from .tables import OK, tables_of


@kernel
def fly_ref(tr, dt, x, tag, image, nlocal):
    """exchange.fly: (bound on the distance any sphere moved, m; every x written finite)."""
    return fly(tables_of(tr), dt, x, tag, image, nlocal)


@kernel
def contact_step_ref(tr, cand, out, p, broken, log, nlog_max):
    """step.contact_step: the literal rules."""
    return contact_step(tables_of(tr), cand, out, p, broken, log, nlog_max)


@kernel
def reading_contact_step_ref(tr, cand, out, p, broken, log, nlog_max, ws):
    """step.reading_contact_step: the section 9 readings but contacts prestep."""
    return reading_contact_step(tables_of(tr), cand, out, p, broken, log, nlog_max, ws)


@kernel
def prestep_contact_step_ref(tr, cand, out, p, broken, ws):
    """prestep.contact_step: contacts prestep."""
    return prestep_contact_step(tables_of(tr), cand, out, p, broken, ws)


@kernel
def touching_ref(tr, cand, out):
    """contacts.touching: the touching pairs of cand into out, in cand's order; their number."""
    return touching(tables_of(tr), cand, out)


@kernel
def resolve_step_ref(tr, contacts, m, p, broken, log, nlog_max):
    """step.resolve_step, the literal rules (no workspace)."""
    return resolve_step(tables_of(tr), contacts, m, p, broken, log, nlog_max, None)


@kernel
def reading_resolve_step_ref(tr, contacts, m, p, broken, log, nlog_max, ws):
    """step.resolve_step under the section 9 readings but contacts prestep."""
    return resolve_step(tables_of(tr), contacts, m, p, broken, log, nlog_max, ws)


@kernel
def prestep_resolve_step_ref(tr, contacts, m, p, broken, ws):
    """prestep.resolve_step: contacts prestep."""
    return prestep_resolve_step(tables_of(tr), contacts, m, p, broken, ws)


@kernel
def apply_image_changes_ref(tr, tag, image, nlocal):
    """exchange.apply_image_changes: the pending image-flag changes added to the local atoms."""
    apply_image_changes(tables_of(tr), tag, image, nlocal)


@kernel
def resolve_own_ref(tr, contacts, m, nranks, rank, parent, label, p, broken, log):
    """islands.resolve_own, the literal rules: (ints, floats, islands, largest island)."""
    return resolve_own(tables_of(tr), contacts, m, nranks, rank, parent, label, p, broken, log,
                       None)


@kernel
def reading_resolve_own_ref(tr, contacts, m, nranks, rank, parent, label, p, broken, log, ws):
    """islands.resolve_own under the section 9 readings but contacts prestep."""
    return resolve_own(tables_of(tr), contacts, m, nranks, rank, parent, label, p, broken, log,
                       ws)


@kernel
def resolve_logged_ref(tr, contacts, m, p, broken, log):
    """islands.resolve_logged, the literal rules: (code, impacts, dL_img terms)."""
    return resolve_logged(tables_of(tr), contacts, m, p, broken, log, None)


@kernel
def reading_resolve_logged_ref(tr, contacts, m, p, broken, log, ws):
    """islands.resolve_logged under the section 9 readings but contacts prestep."""
    return resolve_logged(tables_of(tr), contacts, m, p, broken, log, ws)


@kernel
def apply_shares_ref(tr, ints, floats, ioff, foff, rank):
    """islands.apply_shares, then the totals as resolve_step gives them: (code, impacts,
    momentum (3,), kinetic energy, mass), the last three only after an impact."""
    t = tables_of(tr)
    code, nimp = apply_shares(t, ints, floats, ioff, foff, rank)
    if code != OK or nimp == 0:
        return code, nimp, np.zeros(3), 0.0, 0.0
    P, ke, mt = kinetic_totals(t)
    return code, nimp, P, ke, mt
