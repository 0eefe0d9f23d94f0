"""`lammps-agglom render`: pictures of the aggregates in an engine dump, rendered by OVITO's
offscreen Tachyon renderer.

    lammps-agglom render DUMP [--frame K | --all] -o OUT.png | OUT.gif [--top N]
    python analysis/render.py DUMP ...      (the same, from a checkout)

Spheres are drawn at their radii (the dump's ``radius`` column, else ``r`` of FILE.json). The N
largest aggregates (default 10) each get their own colour; other aggregates are a darker grey,
free spheres (aggregates of one) light grey and partly transparent, so that the aggregates
inside the box show. The periodic box is drawn; spheres are drawn wrapped into it unless
``--unwrap`` unwraps them by their image flags (ix iy iz) and moves each aggregate back by
whole box vectors until its centre is in the box: every aggregate is then whole, sticking out
where it crosses a face. ``--all`` (or a ``.gif`` output) renders every frame into an animated
GIF (one GIF frame per dump frame, assembled by Pillow); colours follow an aggregate from
frame to frame while it keeps its id and stays among the N largest.

Needs the ``ovito`` module (PyPI, 3.17) and a Vulkan loader and driver (Debian's ``libvulkan1``
and ``mesa-vulkan-drivers``, software rendering, no GPU needed); scripts/setup.sh installs
both. Where either is missing the script says so in one line, with the fix, and exits 2.
Exit status: 0 on success, 1 if the dump cannot be read, 2 on bad usage or missing renderer.
See docs/analysis.md ("Pictures").
"""
from __future__ import annotations

import argparse
import colorsys
import ctypes.util
import math
import os
import sys
import tempfile

import numpy as np

from ..stats import aggregate_stats
from .dump import read_meta, scan_dump, time_per_step_from_meta

#: The pinned OVITO release (scripts/setup.sh, pyproject extra ``render``).
OVITO_VERSION = "3.17.2"
#: ovito and its dependencies, installed with --no-deps beside numpy 1.x (ovito declares numpy>=2)
OVITO_PINS = (f"ovito=={OVITO_VERSION}", "PySide6-Essentials==6.12.1", "shiboken6==6.12.1",
              "traits==7.3.0")
VULKAN_DEBS = "libvulkan1 mesa-vulkan-drivers"
FIX_OVITO = (f"pip install --no-deps {OVITO_PINS[0]} "
             + " ".join(f"'{pin}'" for pin in OVITO_PINS[1:])
             + " in this venv, or run scripts/setup.sh")
FIX_VULKAN = f"apt-get install {VULKAN_DEBS} (as root), or run scripts/setup.sh"

#: Free spheres (aggregates of one): light grey, and this transparency by default.
FREE_RGB = (0.85, 0.85, 0.85)
#: Aggregates of >= 2 spheres that are not among the --top N largest.
OTHER_RGB = (0.60, 0.60, 0.64)
#: Distinct colours for the largest aggregates: matplotlib's tab10 without its grey (grey means
#: "free" here); beyond these, saturated hues spaced by the golden ratio (tab20's pale
#: companions would read as grey once shaded).
_PALETTE_HEX = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
                "#bcbd22", "#17becf")
BACKGROUND_RGB = (1.0, 1.0, 1.0)
#: Viewing direction, from above a front corner of the box.
CAMERA_DIR = (-1.0, -0.62, -0.48)


def palette(n: int) -> np.ndarray:
    """``n`` distinct RGB colours (rows, 0..1), none of them grey."""
    cols = [tuple(int(h[i:i + 2], 16) / 255.0 for i in (1, 3, 5)) for h in _PALETTE_HEX]
    k = 0
    while len(cols) < n:
        cols.append(colorsys.hsv_to_rgb((0.13 + 0.618034 * k) % 1.0, 0.75, 0.85))
        k += 1
    return np.array(cols[:n], dtype=float).reshape(n, 3)


def assign_slots(agg_ids, top: int, previous: dict | None = None):
    """The palette slot of each of the ``top`` largest aggregates of >= 2 spheres.

    ``agg_ids``: one aggregate id per sphere. Aggregates are ranked by size, ties by the
    smaller id. Without ``previous`` the slot is the rank (0 = largest). With ``previous``
    (the mapping returned for the frame before), an aggregate that keeps its id keeps its
    slot, so that colours follow it through an animation; new ones take the free slots.
    Returns ``(slots, ranked)``: ``slots`` maps aggregate id to slot; ``ranked`` lists
    ``(agg_id, size)`` of those aggregates, largest first.
    """
    ids, counts = np.unique(np.asarray(agg_ids, dtype=np.int64), return_counts=True)
    order = np.lexsort((ids, -counts))
    ranked = [(int(ids[i]), int(counts[i])) for i in order if counts[i] >= 2][:max(top, 0)]
    slots, used = {}, set()
    for agg, _ in ranked:
        s = (previous or {}).get(agg)
        if s is not None and s < top and s not in used:
            slots[agg] = s
            used.add(s)
    free = (s for s in range(top) if s not in used)
    for agg, _ in ranked:
        if agg not in slots:
            slots[agg] = next(free)
    return slots, ranked


def sphere_colours(agg_ids, slots: dict, top: int):
    """Per-sphere RGB (N x 3) and a boolean mask of free spheres, for :func:`assign_slots`'s
    ``slots``."""
    ids = np.asarray(agg_ids, dtype=np.int64)
    uniq, inverse, counts = np.unique(ids, return_inverse=True, return_counts=True)
    size = counts[inverse]
    rgb = np.empty((ids.size, 3))
    rgb[:] = OTHER_RGB
    free = size == 1
    rgb[free] = FREE_RGB
    pal = palette(max(top, 1))
    slot_of = np.array([slots.get(int(a), -1) for a in uniq])[inverse]
    hit = slot_of >= 0
    rgb[hit] = pal[slot_of[hit]]
    return rgb, free


def unwrap_aggregates(pos, images, agg_ids, origin, lengths):
    """Positions (m) with every aggregate whole and its centre in the box.

    Each sphere is unwrapped by its image flags (x + ix Lx, ...), which makes every aggregate
    contiguous (the engine keeps the flags consistent), then each aggregate is moved back by
    the whole box vector that brings its mean centre into the box: free spheres end where they
    were dumped, aggregates stick out of the box where they cross its faces. Orthogonal box.
    """
    lengths = np.asarray(lengths, dtype=float)
    origin = np.asarray(origin, dtype=float)
    x = np.asarray(pos, dtype=float) + np.asarray(images, dtype=float) * lengths
    uniq, inverse = np.unique(np.asarray(agg_ids, dtype=np.int64), return_inverse=True)
    centre = np.zeros((uniq.size, 3))
    np.add.at(centre, inverse, x)
    centre /= np.bincount(inverse, minlength=uniq.size)[:, None]
    shift = np.floor((centre - origin) / lengths) * lengths
    return x - shift[inverse]


def frame_camera(points, reach, direction, fov, size, top=0.0, margin=0.05):
    """Camera position (m) looking along ``direction`` that fits every point (``points``, m,
    each grown by ``reach``) into the image ``size`` (w, h), centred, with ``margin`` (a
    fraction of the half-image) on each side and the top fraction ``top`` left free for the
    label. ``fov`` (rad) spans the narrower side, as in OVITO's viewport; z is up.
    """
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    right = np.cross(d, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, d)
    t = math.tan(0.5 * fov)
    tan_w, tan_h = (t * size[0] / size[1], t) if size[0] >= size[1] else (t, t * size[1] / size[0])
    # the usable window in normalised image coordinates (-1..1 each way)
    x_lim = 1.0 - margin
    y_lo, y_hi = -1.0 + margin, 1.0 - margin - 2.0 * top
    pts = np.asarray(points, float)
    centre = 0.5 * (pts.min(0) + pts.max(0))
    dist = 2.0 * (float(np.max(np.linalg.norm(pts - centre, axis=1))) + reach) / t
    for _ in range(6):  # fixed point: re-centre and re-scale on the projected extents
        q = pts - (centre - d * dist)
        w = np.maximum(q @ d, 1e-12)
        x = (q @ right) / (w * tan_w)
        y = (q @ up) / (w * tan_h)
        gx, gy = reach / (w * tan_w), reach / (w * tan_h)
        x0, x1 = (x - gx).min(), (x + gx).max()
        y0, y1 = (y - gy).min(), (y + gy).max()
        w_mid = float(np.median(w))
        centre = centre + right * (0.5 * (x0 + x1)) * w_mid * tan_w \
            + up * (0.5 * (y0 + y1) - 0.5 * (y_lo + y_hi)) * w_mid * tan_h
        scale = max((x1 - x0) / (2 * x_lim), (y1 - y0) / (y_hi - y_lo))
        dist *= scale
    return tuple(centre - d * dist)


class Usage(Exception):
    """Bad usage: one ERROR line, exit 2."""


def _fail(msg: str, code: int) -> int:
    print(f"ERROR: {msg}", file=sys.stderr)
    return code


def load_ovito():
    """The ovito modules, or a Usage error naming what is missing and the fix."""
    try:
        import ovito  # noqa: F401
        from ovito.io import import_file
        from ovito.vis import TachyonRenderer, TextLabelOverlay, Viewport
    except ImportError as exc:
        raise Usage(f"render.py needs OVITO's Python module ({exc}); fix: {FIX_OVITO}") from None
    if ctypes.util.find_library("vulkan") is None:
        raise Usage(f"render.py: no Vulkan loader (libvulkan.so.1), which OVITO's renderer "
                    f"needs even offscreen; fix: {FIX_VULKAN}")
    return import_file, TachyonRenderer, TextLabelOverlay, Viewport


def build_parser(prog="render.py"):
    p = argparse.ArgumentParser(
        prog=prog,
        description="Render the spheres of a lammps-agglom dump, coloured by aggregate "
                    "(OVITO, Tachyon renderer), as a PNG (one frame) or an animated GIF.")
    p.add_argument("dump", metavar="DUMP", help="dump file with id i_agg x y z radius ix iy iz")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--frame", type=int, metavar="K",
                       help="frame to draw, 0-based; negative counts from the end "
                            "(default: the last)")
    which.add_argument("--all", action="store_true",
                       help="every frame, as an animated GIF (the default for -o NAME.gif)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.png|OUT.gif")
    p.add_argument("--top", type=int, default=10, metavar="N",
                   help="the N largest aggregates get their own colours (default %(default)d)")
    p.add_argument("--size", type=int, nargs=2, metavar=("W", "H"),
                   help="image size in pixels (default 800 800 for PNG, 480 480 for GIF)")
    p.add_argument("--unwrap", action="store_true",
                   help="unwrap by the image flags so that every aggregate is whole, its "
                        "centre in the box (default: spheres wrapped into the box)")
    p.add_argument("--free-transparency", type=float, default=0.6, metavar="X",
                   help="transparency of free spheres, 0 (opaque) to 1 (invisible); "
                        "default %(default)g")
    p.add_argument("--fps", type=float, default=4.0, help="GIF frames per second (default 4)")
    p.add_argument("--every", type=int, default=1, metavar="K",
                   help="GIF: every K-th frame (default 1)")
    p.add_argument("--no-label", action="store_true", help="no text line (step, T, Q_a, Q_b)")
    return p


def _check_args(args):
    ext = os.path.splitext(args.output)[1].lower()
    if ext not in (".png", ".gif"):
        raise Usage(f"-o {args.output}: the output must end in .png (one frame) or .gif "
                    "(animation)")
    anim = args.all or (ext == ".gif" and args.frame is None)
    if anim and ext != ".gif":
        raise Usage(f"--all makes an animation: use -o NAME.gif, not {args.output}")
    if not anim and ext == ".gif":
        raise Usage(f"--frame {args.frame} makes one picture: use -o NAME.png, or --all")
    if args.top < 0:
        raise Usage(f"--top {args.top}: must be >= 0 (number of aggregates to colour)")
    if not 0.0 <= args.free_transparency <= 1.0:
        raise Usage(f"--free-transparency {args.free_transparency}: must be in [0, 1]")
    if args.size and min(args.size) < 16:
        raise Usage(f"--size {args.size[0]} {args.size[1]}: at least 16 pixels each way")
    if args.fps <= 0 or args.every < 1:
        raise Usage(f"--fps {args.fps} --every {args.every}: fps > 0 and every >= 1")
    _check_output(args.output)
    return anim


def _check_output(path):
    """-o must be writable before any frame is rendered (an animation takes a minute)."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise Usage(f"-o {path}: it is a folder; give a file name, e.g. -o "
                    f"{os.path.join(path, 'aggregates.png')}")
    if not os.path.isdir(folder):
        raise Usage(f"-o {path}: its folder {folder} does not exist; create it or give -o in "
                    "an existing folder")
    if not os.access(folder, os.W_OK):
        raise Usage(f"-o {path}: its folder {folder} is not writable; give -o in a writable "
                    "folder")


def _agg_ids(data):
    """Aggregate ids of a frame's spheres, as integers (OVITO reads i_agg as floats)."""
    return np.rint(np.asarray(data.particles["i_agg"])).astype(np.int64)


def main(argv=None, prog="render.py") -> int:
    args = build_parser(prog).parse_args(argv)
    try:
        anim = _check_args(args)
        if os.path.isdir(args.dump):
            return _fail(f"{args.dump} is a folder, not a dump file; give the dump itself, e.g. "
                         f"{os.path.join(args.dump, 'dump.agglom')}", 1)
        if not os.path.isfile(args.dump):
            return _fail(f"{args.dump}: no such file", 1)
        scan = scan_dump(args.dump)
        if scan.n_frames == 0:
            return _fail(scan.error.one_line() if scan.error else
                         f"{args.dump}: no complete frame", 1)
        if "i_agg" not in scan.columns:
            return _fail(f"{args.dump}: no 'i_agg' column (columns: {' '.join(scan.columns)});"
                         " the colours need it: dump ID all custom N FILE id i_agg x y z ... ", 1)
        meta = read_meta(args.dump)
        radius = None
        if "radius" not in scan.columns:
            radius = (meta or {}).get("r")
            if radius is None:
                return _fail(f"{args.dump}: no 'radius' column and no r in {args.dump}.json; "
                             "add radius to the dump command", 1)
        if args.unwrap and not {"ix", "iy", "iz"} <= set(scan.columns):
            raise Usage(f"--unwrap needs the image flags ix iy iz in {args.dump}")
        n = scan.n_frames
        if scan.error:  # render what is complete, say what is not
            print(f"warning: {scan.error.one_line()}; rendering the {n} complete frame(s)",
                  file=sys.stderr)
        if not anim:
            k = args.frame if args.frame is not None else -1
            if not -n <= k < n:
                raise Usage(f"--frame {k}: {args.dump} has {n} frame(s), valid 0..{n - 1} "
                            f"or -{n}..-1")
            frames = [k % n]
        else:
            frames = list(range(0, n, args.every))
        import_file, TachyonRenderer, TextLabelOverlay, Viewport = load_ovito()
    except Usage as exc:
        return _fail(str(exc), 2)
    size = tuple(args.size) if args.size else ((480, 480) if anim else (800, 800))
    # OVITO's render thread and Qt write their own lines to file descriptor 2 when Vulkan
    # fails; they are held back, and shown only if the rendering fails for another reason.
    with tempfile.TemporaryFile(mode="w+b") as held:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(held.fileno(), 2)
        try:
            render(args, frames, anim, size, meta, radius, import_file, TachyonRenderer,
                   TextLabelOverlay, Viewport)
            error = None
        except RuntimeError as exc:
            error = str(exc)
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
        if error is not None and "Vulkan" in error:
            return _fail("render.py: OVITO could not start Vulkan (no Vulkan driver found); "
                         f"fix: {FIX_VULKAN}", 2)
        held.seek(0)
        chatter = held.read().decode(errors="replace")
        if chatter.strip():
            sys.stderr.write(chatter)
        if error is not None:
            return _fail(f"{args.dump}: OVITO: {error.splitlines()[0]}", 1)
    print(f"render.py: wrote {args.output} ({len(frames)} frame(s), {size[0]}x{size[1]})")
    return 0


def render(args, frames, anim, size, meta, radius, import_file, TachyonRenderer,
           TextLabelOverlay, Viewport):
    """Build the OVITO pipeline (colours, optional unwrapping, label) and render."""
    pipeline = import_file(args.dump)
    tps = time_per_step_from_meta(meta)

    # Slots first, frame by frame, so that an aggregate keeps its colour through the GIF.
    # and the region to frame: every rendered frame's spheres (unwrapped ones reach past the
    # box) and the box, so that the camera stays put through an animation.
    slots_of, prev = {}, None
    points, reach = [], 0.0
    for f in frames:
        src = pipeline.source.compute(f)
        agg = _agg_ids(src)
        slots, ranked = assign_slots(agg, args.top, prev)
        slots_of[f] = (slots, ranked)
        prev = slots
        cell = np.asarray(src.cell[...])
        points.append(cell[:, 3] + np.array([[i, j, k] for i in (0, 1) for j in (0, 1)
                                             for k in (0, 1)]) @ cell[:, :3].T)
        pos = np.asarray(src.particles["Position"], dtype=float)
        if args.unwrap:
            pos = unwrap_aggregates(pos, src.particles["Periodic Image"], agg, cell[:, 3],
                                    np.diag(cell[:, :3]))
        points.append(pos)
        reach = max(reach, float(radius) if radius is not None
                    else float(np.max(src.particles["Radius"])))
    points = np.concatenate(points)
    label_slots = slots_of[frames[0]][0]

    def colour(frame, data):
        agg = _agg_ids(data)
        slots, ranked = slots_of.get(frame, (label_slots, []))
        rgb, free = sphere_colours(agg, slots, args.top)
        data.particles_.create_property("Color", data=rgb)
        data.particles_.create_property(
            "Transparency", data=np.where(free, args.free_transparency, 0.0))
        if radius is not None:
            data.particles_.create_property("Radius", data=np.full(agg.size, float(radius)))
        if args.unwrap:
            cell = np.asarray(data.cell[...])
            data.particles_.positions_[...] = unwrap_aggregates(
                data.particles["Position"], data.particles["Periodic Image"], agg, cell[:, 3],
                np.diag(cell[:, :3]))
        st = aggregate_stats(agg)
        step = int(data.attributes.get("Timestep", 0))
        when = f"step {step}" + (f", T = {step * tps:.3g}" if tps else "")
        big = ", ".join(str(s) for _, s in ranked[:5]) or "none"
        data.attributes["AgglomWhen"] = when
        data.attributes["AgglomStats"] = f"Q_a = {st.Q_a:.3f}, Q_b = {st.Q_b:.3f}, largest: {big}"

    pipeline.modifiers.append(colour)
    cell_vis = pipeline.source.data.cell.vis
    cell_vis.line_width = 0.15 * reach  # box edges in world units (m): thin beside a sphere
    cell_vis.rendering_color = (0.1, 0.1, 0.1)
    pipeline.add_to_scene()

    vp = Viewport(type=Viewport.Type.Perspective, camera_dir=CAMERA_DIR, fov=math.radians(35))
    if not args.no_label:  # two overlays: a text label draws one line
        for row, attr in enumerate(("AgglomWhen", "AgglomStats")):
            vp.overlays.append(TextLabelOverlay(
                text=f"[{attr}]", pipeline=pipeline, alignment=0x0001 | 0x0020,
                offset_x=0.01, offset_y=-0.01 - 0.04 * row, font_size=0.03,
                text_color=(0.1, 0.1, 0.1)))
    # Fit what the frames hold into the image, with a margin (and room at the top for the
    # label); the camera stays put through an animation.
    vp.camera_pos = frame_camera(points, reach, CAMERA_DIR, vp.fov, size,
                                 top=0.0 if args.no_label else 0.1)
    renderer = TachyonRenderer(ambient_occlusion=True, antialiasing_samples=8)
    if not anim:
        vp.render_image(filename=args.output, size=size, frame=frames[0],
                        background=BACKGROUND_RGB, renderer=renderer)
    else:
        # OVITO writes GIFs too, but its encoder repeats frames to reach its own frame rate;
        # Pillow keeps one GIF frame per dump frame and the requested duration.
        from PIL import Image
        with tempfile.TemporaryDirectory() as tmp:
            images = []
            for f in frames:
                png = os.path.join(tmp, f"frame{f:06d}.png")
                vp.render_image(filename=png, size=size, frame=f, background=BACKGROUND_RGB,
                                renderer=renderer)
                with Image.open(png) as im:
                    images.append(im.convert("RGB").quantize(colors=255, dither=Image.NONE))
            images[0].save(args.output, save_all=True, append_images=images[1:], loop=0,
                           duration=int(round(1000.0 / args.fps)), optimize=False)
    pipeline.remove_from_scene()


if __name__ == "__main__":
    sys.exit(main())
