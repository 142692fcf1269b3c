"""``spatialkey pose``, ``spatialkey keys`` and ``spatialkey import-seed``: the core on the command line."""

from __future__ import annotations

import json
import os
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy and the core load in the handlers: `spatialkey --help` stays fast
    import numpy as np


def register(sub) -> None:
    p = sub.add_parser("pose", help="print the pose a keyframe file gives at cursor positions")
    p.add_argument("keyfile", metavar="KEYFILE", help="keyframe file (spatialkey.keyframes/1 JSON)")
    p.add_argument("coords", metavar="X Y Z", nargs="+", type=float,
                   help="one or more cursor positions, three numbers each")
    p.add_argument("--json", action="store_true", help="print a JSON list, one object per cursor")
    p.add_argument("--method", default="polar", choices=("polar", "paper", "gram-schmidt"),
                   help="how blended matrices become rotations (default: polar, the nearest)")
    p.set_defaults(func=_pose)

    p = sub.add_parser(
        "keys", help="list a keyframe file's keys and check their layout",
        description="List a keyframe file's keys (cursor, root, each joint's turn) and check "
                    "their layout: a flat or thin layout, keys too close together, a high "
                    "condition number, each with what to do.")
    p.add_argument("keyfile", metavar="KEYFILE", help="keyframe file (spatialkey.keyframes/1 JSON)")
    p.set_defaults(func=_keys)

    p = sub.add_parser(
        "import-seed", help="convert a seed-project SpatialKeyFrame.txt to JSON",
        description="Convert the key file of the seed project (the Unity prototype of "
                    "spatial keyframing that spatialkey started from) to a spatialkey keyframe "
                    "file. Its SpatialKeyFrame.txt holds one joint's keys, each a quaternion "
                    "line [x, y, z, w] then a Cursor[x, y, z] line; the keys are named key1, "
                    "key2, ... A sample ships as spatialkey/examples/SpatialKeyFrame.txt.")
    p.add_argument("source", metavar="IN.txt",
                   help="the seed project's SpatialKeyFrame.txt")
    p.add_argument("target", metavar="OUT.json", help="the keyframe file to write (JSON)")
    p.add_argument("--joint", required=True, metavar="NAME",
                   help="the joint the file's quaternions belong to")
    p.add_argument("--force", action="store_true", help="overwrite OUT.json if it exists")
    p.set_defaults(func=_import_seed)


def _cursors(coords: list[float]) -> np.ndarray:
    import numpy as np

    if len(coords) % 3:
        raise ValueError(f"cursor positions come in threes (X Y Z); got {len(coords)} numbers")
    return np.asarray(coords, dtype=float).reshape(-1, 3)


def _pose(args) -> int:
    import numpy as np

    from spatialkey import KeyframeSet

    ks = KeyframeSet.load(args.keyfile)
    cursors = _cursors(args.coords)
    poses = ks.poses_at(cursors, method=args.method)
    if args.json:
        out = [{"cursor": c.tolist(), "root": p.root.tolist(),
                "rotations": {j: r.tolist() for j, r in zip(p.joints, p.rotations, strict=True)}}
               for c, p in zip(cursors, poses, strict=True)]
        json.dump(out, sys.stdout, indent=2)
        print()
        return 0
    width = max(len(j) for j in ks.joints) if ks.joints else 4
    for c, p in zip(cursors, poses, strict=True):
        weights = np.abs(ks.key_weights(c))
        share = weights / (weights.sum() or 1.0)  # as the live panel shows it (docs/performing.md)
        strongest = ", ".join(f"{ks.keys[i].name} {share[i]:.0%}"
                              for i in np.argsort(-share)[:3])
        print(f"cursor {_vec(c)}   root {_vec(p.root)}   largest shares of the pose: "
              f"{strongest}")
        for joint, r in zip(p.joints, p.rotations, strict=True):
            rows = "  ".join(_vec(row) for row in r)
            print(f"  {joint:<{width}}  {rows}   ({rotation_angle_deg(r):.1f}°)")
    return 0


def _keys(args) -> int:
    from spatialkey import KeyframeSet

    ks = KeyframeSet.load(args.keyfile)
    print(f"{args.keyfile}: {len(ks)} keys, joints {', '.join(ks.joints) or '(none)'}")
    width = max((len(n) for n in ks.names), default=4)
    for k in ks.keys:
        turns = " ".join(f"{rotation_angle_deg(r):5.1f}" for r in k.rotations)
        print(f"  {k.name:<{width}}  cursor {_vec(k.cursor)}  root {_vec(k.root)}  "
              f"turn° {turns}")
    if not ks.keys:
        print("layout: no keys yet")
        return 0
    for line in layout_lines(ks):
        print(line)
    return 0


#: A cursor moved a tenth of the layout's size off the keys' plane (or line) that changes
#: a key's weight by this much or more (a whole key's pose is 1) swings the pose hard. Keys
#: spread well in all directions give about 0.15 (the shipped figure's: 0.14); a thin
#: layout up to 0.5–1.2 around the spread ratio where the damping starts, less as it
#: flattens further (the damping's doing).
SWING_HARD = 0.5
#: Keys whose weights a tenth of the layout's size off their plane (or line) are within this
#: of those of the same keys pressed onto it are as good as flat there: the pose is all but
#: mirrored about it (spread ratios under about 0.005–0.01).
MIRRORED_GAP = 0.1
#: Two keys closer than this share of the layout's size blend abruptly.
CLOSE_SHARE = 0.02


def off_plane(ks) -> tuple[float, float]:
    """(swing, gap) a tenth of the layout's size either side of the span's thinnest
    direction, at each key and the keys' mean: swing, the most a key's weight changes per
    that step (central differences); gap, the most a key's weight differs from the weights
    of the keys pressed flat along it (which are mirrored about it)."""
    import numpy as np

    from spatialkey.rbf import LinearRBF

    layout = ks.layout()
    cursors = np.stack([k.cursor for k in ks.keys])
    mean = cursors.mean(axis=0)
    thinnest = np.linalg.svd(cursors - mean)[2][layout.rank - 1]
    step = 0.1 * layout.size * thinnest
    ahead = np.array([ks.key_weights(p + step) for p in (mean, *cursors)])
    behind = np.array([ks.key_weights(p - step) for p in (mean, *cursors)])
    pressed = LinearRBF(cursors - np.outer((cursors - mean) @ thinnest, thinnest))
    flat = pressed.cardinal(np.vstack([mean, cursors]) + step)
    flat_behind = pressed.cardinal(np.vstack([mean, cursors]) - step)
    return (float(np.abs(ahead - behind).max()) / 2,
            float(max(np.abs(ahead - flat).max(), np.abs(behind - flat_behind).max())))


def layout_lines(ks) -> list[str]:
    """The layout check, as printed by ``spatialkey keys`` (and the demo).

    Nearly flat is where the fit's flatness damping starts (`spatialkey.rbf.FLAT_SPREAD`):
    the line says how much of the slope off the plane (or line) the fit keeps, and how hard
    the pose swings there. Two stronger lines follow from what is measured, not from the
    spread: the pose swings hard off it (`SWING_HARD`), or it is all but mirrored about it
    (`MIRRORED_GAP`)."""
    import numpy as np

    from spatialkey.rbf import FLAT_SPREAD

    layout = ks.layout()
    spans = {0: "a point (one key: a constant pose)", 1: "a line", 2: "a plane",
             3: "all three dimensions"}
    lines = [f"layout: rank {layout.rank}, the keys span {spans[layout.rank]}; "
             f"size {layout.size:.3g}"]
    if layout.rank < 3 and layout.n_keys > layout.rank + 1:
        lines.append("  off that span the pose is mirrored about it: "
                     "add a key off it to control that direction")
    flat = layout.rank >= 2 and layout.spread_ratio < FLAT_SPREAD
    shape = "in a plane" if layout.rank == 3 else "on a line"
    nearly = f"keys nearly {shape}: add a key off it"
    swing, gap = off_plane(ks) if layout.rank >= 2 else (0.0, np.inf)
    if flat:
        lines.append(f"  keys nearly {shape}: the thinnest spread is {layout.spread_ratio:.1%} "
                     f"of the widest, under the {FLAT_SPREAD:.0%} where the fit starts damping "
                     f"slopes; off it the pose's slope is damped to "
                     f"{layout.flat_slope_kept:.1%} of what the keys' offsets from it give: add "
                     "a key off it to control that direction")
    if swing >= SWING_HARD:
        moves, fix = ("off it", "") if flat else ("along the thinnest spread",
                                                  ": add a key further out along it")
        lines.append(f"  -- cursor moves {moves} swing the pose hard: a tenth of the layout's "
                     f"size moves a key's weight by up to {swing:.2f} (well-spread keys: about "
                     f"0.15){fix}")
    if flat and gap < MIRRORED_GAP:
        lines.append(f"  -- off it the pose is all but mirrored about it (key weights within "
                     f"{gap:.2f} of keys exactly {shape}): the keys' offsets from it do not "
                     "steer that direction")
    if layout.closest is not None:
        a, b, dist = layout.closest
        share = dist / layout.size
        lines.append(f"closest pair: {a} and {b}, {dist:.3g} apart ({share:.1%} of the size)"
                     + ("  -- very close: the blend between them will be abrupt"
                        if share < CLOSE_SHARE else ""))
    why = ks.box_beyond_reach(-np.ones(3), np.ones(3), "the -1..1 box's corner")
    if why:
        lines.append(f"reach -- too small: {why}; a run whose cursor goes there stops (teach's "
                     "box and an input's default range are -1..1): spread the keys' cursors, "
                     "or give the profile a [cursor] box near the keys")
    cond = layout.condition_number
    if cond <= 1e6:
        verdict = "  (fine)"
    elif flat:
        verdict = f"  -- high: {nearly}"
    else:
        verdict = "  -- high: small cursor moves near the close keys make large pose changes"
    lines.append(f"condition number: {cond:.3g}{verdict}")
    return lines


def _import_seed(args) -> int:
    from spatialkey.files import check_output, import_seed

    check_output(args.target, force=args.force, inputs=[args.source])
    if not os.path.isfile(args.source):
        raise ValueError(f"{args.source}: no such file; give the seed project's "
                         "SpatialKeyFrame.txt (a sample ships as "
                         "spatialkey/examples/SpatialKeyFrame.txt)")
    ks = import_seed(args.source, args.joint)
    ks.save(args.target, replace=args.force)
    print(f"{args.target}: {len(ks)} keys for joint {args.joint!r} from {args.source}")
    return 0


def _vec(v) -> str:
    return "[" + " ".join(f"{x:+.3f}" for x in v) + "]"


def rotation_angle_deg(r: np.ndarray) -> float:
    """The rotation's angle about its axis, in degrees."""
    import numpy as np

    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))))
