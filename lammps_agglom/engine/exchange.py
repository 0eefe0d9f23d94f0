"""Moving values between the replicated tables and LAMMPS's per-atom arrays ("arrays back").

Plain data movement, compiled so that it costs little next to a LAMMPS step. Image flags are
decoded as in LAMMPS with 32-bit imageint: 10 bits per dimension, offset 512.
"""
import numpy as np

from .flight import advance
from .jit import inline, kernel

IMGMAX = 512
IMGMASK = 1023
IMGBITS = 10
IMG2BITS = 20


@inline
def decode_image(img):
    return ((img & IMGMASK) - IMGMAX, ((img >> IMGBITS) & IMGMASK) - IMGMAX,
            (img >> IMG2BITS) - IMGMAX)


@kernel
def decode_images(image):
    """(n, 3) int64 image flags ix, iy, iz of an array of LAMMPS's encoded flags."""
    out = np.empty((image.shape[0], 3), dtype=np.int64)
    for k in range(image.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = decode_image(image[k])
    return out


@inline
def encode_image(ix, iy, iz):
    return ((iz + IMGMAX) << IMG2BITS) | ((iy + IMGMAX) << IMGBITS) | (ix + IMGMAX)


@kernel
def fly(t, dt, x, tag, image, nlocal):
    """Free flight over dt (s) and the local atoms' x written, in one compiled call. Returns
    advance's bound on the distance any sphere moved (m), and whether every x written is
    finite (write_positions)."""
    moved = advance(t, dt)
    return moved, write_positions(t, x, tag, image, nlocal)


@kernel
def write_positions(t, x, tag, image, nlocal):
    """x of the local atoms from the unwrapped table positions: x = pos - image * box.
    Returns whether every coordinate written is finite: a NaN would end LAMMPS at its next
    neighbor build, so the driver checks this flag. A running sum of the coordinates carries
    any NaN or inf (coordinates within the box cannot overflow it); its one add per atom hides
    behind the loop's other work (measured: the loop's cost, where a per-atom test of each
    coordinate cost 10-40 us more at 10^4 and numpy's sum of x afterwards 10-25 us)."""
    acc = 0.0
    for k in range(nlocal):
        s = tag[k] - 1
        ix, iy, iz = decode_image(image[k])
        x0 = t.pos[s, 0] - ix * t.box[0]
        x1 = t.pos[s, 1] - iy * t.box[1]
        x2 = t.pos[s, 2] - iz * t.box[2]
        x[k, 0] = x0
        x[k, 1] = x1
        x[k, 2] = x2
        acc += x0 + x1 + x2
    return acc - acc == 0.0


@kernel
def apply_image_changes(t, tag, image, nlocal):
    """Add the pending image-flag changes of re-imaged spheres to the local atoms' flags."""
    for k in range(nlocal):
        s = tag[k] - 1
        # element reads, not a row view: a view per atom costs a reference count (measured 6x)
        d0 = t.imgdelta[s, 0]
        d1 = t.imgdelta[s, 1]
        d2 = t.imgdelta[s, 2]
        if d0 != 0 or d1 != 0 or d2 != 0:
            ix, iy, iz = decode_image(image[k])
            image[k] = encode_image(ix + d0, iy + d1, iz + d2)


def add_image_changes(image, k, deltas):
    """The image-flag changes deltas ((m, 3) int) added to LAMMPS's encoded flags of the
    local atoms k (m,): the decomposed engine's own spheres' changes (numpy: a merge's
    spheres only, at the steps that re-imaged some)."""
    if len(k) == 0:
        return
    d = decode_images(np.ascontiguousarray(image[k])) + np.asarray(deltas, dtype=np.int64)
    image[k] = (((d[:, 2] + IMGMAX) << IMG2BITS) | ((d[:, 1] + IMGMAX) << IMGBITS)
                | (d[:, 0] + IMGMAX)).astype(image.dtype)


@kernel
def write_atoms(t, tag, nlocal, v, omega, agg, off, bonds):
    """Durable per-atom copy for dumps, restarts and data files: velocity v = V + W x (c - X),
    spin omega = W, aggregate id, offset in the body's reference frame and bond partners
    (tags, 0 = none). The aggregates' records are not per atom: a restart keeps them in its
    bodies file (state.body_record)."""
    K = bonds.shape[1]
    for k in range(nlocal):
        s = tag[k] - 1
        a = t.agg[s]
        d0 = t.pos[s, 0] - t.X[a, 0]
        d1 = t.pos[s, 1] - t.X[a, 1]
        d2 = t.pos[s, 2] - t.X[a, 2]
        v[k, 0] = t.V[a, 0] + t.W[a, 1] * d2 - t.W[a, 2] * d1
        v[k, 1] = t.V[a, 1] + t.W[a, 2] * d0 - t.W[a, 0] * d2
        v[k, 2] = t.V[a, 2] + t.W[a, 0] * d1 - t.W[a, 1] * d0
        for r in range(3):
            omega[k, r] = t.W[a, r]
            off[k, r] = t.off[s, r]
        agg[k] = a + 1
        for b in range(K):
            bonds[k, b] = t.bonds[s, b] + 1
