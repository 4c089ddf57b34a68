"""Acclaim ASF (skeleton) + AMC (motion) readers and forward kinematics, vectorised over frames.

What is read (see ``data_specs/mocap.md``):

- ASF ``:units`` — ``length L`` (lengths and root translations are in units of ``1/L`` inch;
  CMU writes ``0.45``), ``angle deg|rad``.
- ASF ``:root`` — ``order`` (the channels of the root line in the AMC, e.g.
  ``TX TY TZ RX RY RZ``), ``axis`` (the rotation order of the root, e.g. ``XYZ``),
  ``position`` / ``orientation`` (rest translation / axis angles of the root).
- ASF ``:bonedata`` — per bone: ``name``, ``direction`` (unit vector in the global rest
  frame), ``length``, ``axis a b c ORDER`` (the bone's local axis frame, Euler angles in
  the file's angle unit), ``dof`` (the rotation channels of the bone in the AMC, in order).
- ASF ``:hierarchy`` — ``parent child child ...`` lines.
- AMC — optional ``:DEGREES`` / ``:RADIANS``, then frames: a frame-number line followed by
  one ``bone v1 v2 ...`` line per bone that has degrees of freedom.

Forward kinematics (column vectors, ``x' = R @ x``)::

    Euler(order, values) = R_{o_k}(v_k) @ ... @ R_{o_1}(v_1)    # first listed axis applied first
    C_b   = Euler(axis order of b, axis angles of b)             # bone's local frame
    M_b   = Euler(dof of b, AMC values of b)                      # motion in that frame
    R_b   = R_parent(b) @ C_b @ M_b @ C_b^T                       # global rotation of bone b
    end_b = end_parent(b) + length_b * R_b @ direction_b          # bone b's END point
    root:  R_root = C_root @ M_root @ C_root^T with C_root = Euler(axis, orientation),
           M_root = Euler(axis, AMC RX/RY/RZ);  position = AMC TX/TY/TZ (``position`` where
           a translation channel is absent).

Rotation matrices are computed with numpy for all frames at once; the only Python loop is
over the bones (~30).  Positions come out in the file's length unit (for CMU: 1/0.45 inch).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._mocap_common import (
    axis_rotation,
    blank_spans,
    first_bad_number,
    matmul_chain,
    parse_numbers,
    scan_lines,
    token_codes,
)

ROT_DOFS = ("rx", "ry", "rz")
TRANS_DOFS = ("tx", "ty", "tz")


@dataclass(frozen=True, eq=False)
class AsfBone:
    """One ASF bone.  ``direction (3,)`` unit vector (global rest frame), ``length`` in file
    units, ``axis (3,)`` Euler angles in the file's angle unit applied in ``axis_order``,
    ``dof`` the AMC channels of the bone in file order (subset of rx, ry, rz)."""

    name: str
    parent: str
    direction: np.ndarray
    length: float
    axis: np.ndarray
    axis_order: str
    dof: tuple[str, ...]


@dataclass(eq=False)
class AsfSkeleton:
    """A parsed ASF file.  ``bones`` is ordered parents-before-children."""

    path: str
    name: str
    length_unit: float
    angle_unit: str
    root_order: tuple[str, ...]
    root_axis: str
    root_position: np.ndarray
    root_orientation: np.ndarray
    bones: dict[str, AsfBone] = field(default_factory=dict)

    @property
    def bone_names(self) -> tuple[str, ...]:
        return tuple(self.bones)

    @property
    def point_names(self) -> tuple[str, ...]:
        """Names of the points FK can return: ``'root'`` then every bone (its END point)."""
        return ("root",) + self.bone_names

    def channels(self) -> dict[str, tuple[str, ...]]:
        """AMC channels: ``{'root': root_order, bone: dof, ...}`` for bones with dof."""
        out = {"root": self.root_order}
        out.update({b.name: b.dof for b in self.bones.values() if b.dof})
        return out

    def ancestors(self, name: str) -> list[str]:
        """Bones from the root down to ``name`` (inclusive); ``[]`` for 'root'."""
        chain = []
        while name != "root":
            chain.append(name)
            name = self.bones[name].parent
        return chain[::-1]


@dataclass(eq=False)
class AmcMotion:
    """A parsed AMC file: ``values[channel_owner] (F, k)`` in the file's units (angles in
    ``angle_unit``), ``frame_numbers (F,)`` as written in the file."""

    path: str
    frame_numbers: np.ndarray
    values: dict[str, np.ndarray]
    angle_unit: str

    @property
    def n_frames(self) -> int:
        return int(self.frame_numbers.shape[0])


# --------------------------------------------------------------------------- ASF
def _floats(tokens, path, lineno, what, n):
    if len(tokens) < n:
        raise InputError(f"{path}: line {lineno}: '{what}' expects {n} numbers, got {len(tokens)}")
    try:
        return np.array([float(t) for t in tokens[:n]])
    except ValueError:
        raise InputError(f"{path}: line {lineno}: '{what}' expects numbers, got '{' '.join(tokens[:n])}'") from None


def _order(token, path, lineno, what):
    o = token.upper()
    if len(o) != 3 or sorted(o) != ["X", "Y", "Z"]:
        raise InputError(f"{path}: line {lineno}: '{what}' order must be a permutation of XYZ, got '{token}'")
    return o


def read_asf(path) -> AsfSkeleton:
    """Parse an ASF file (see the module docstring for what is read)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such ASF file")
    try:
        raw = path.read_text(encoding="latin-1").splitlines()
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None
    section = None
    name = path.stem
    length_unit, angle_unit = 1.0, "deg"
    root_order, root_axis = ("tx", "ty", "tz", "rx", "ry", "rz"), "XYZ"
    root_pos, root_ori = np.zeros(3), np.zeros(3)
    raw_bones: list[dict] = []
    cur: dict | None = None
    hierarchy: list[tuple[int, list[str]]] = []
    seen_bonedata = False
    for i, line in enumerate(raw, start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        tok = line.split()
        if tok[0].startswith(":"):
            section = tok[0][1:].lower()
            rest = tok[1:]
            if section == "name" and rest:
                name = " ".join(rest)
            if section == "bonedata":
                seen_bonedata = True
            if section in ("units", "root") and rest:  # a value on the keyword's own line
                tok = rest
            else:
                continue
        if section == "units":
            k = tok[0].lower()
            if k == "length":
                v = _floats(tok[1:], path, i, "length", 1)[0]
                if v <= 0:
                    raise InputError(f"{path}: line {i}: ':units length' must be > 0, got {v}")
                length_unit = float(v)
            elif k == "angle":
                a = tok[1].lower() if len(tok) > 1 else ""
                if a not in ("deg", "rad"):
                    raise InputError(f"{path}: line {i}: ':units angle' must be deg or rad, got '{a}'")
                angle_unit = a
        elif section == "root":
            k = tok[0].lower()
            if k == "order":
                root_order = tuple(t.lower() for t in tok[1:])
                bad = [t for t in root_order if t not in ROT_DOFS + TRANS_DOFS]
                if bad or len(set(root_order)) != len(root_order):
                    raise InputError(
                        f"{path}: line {i}: root 'order' must list distinct channels among "
                        f"TX TY TZ RX RY RZ, got '{' '.join(tok[1:])}'"
                    )
            elif k == "axis":
                root_axis = _order(tok[1] if len(tok) > 1 else "", path, i, "root axis")
            elif k == "position":
                root_pos = _floats(tok[1:], path, i, "position", 3)
            elif k == "orientation":
                root_ori = _floats(tok[1:], path, i, "orientation", 3)
        elif section == "bonedata":
            k = tok[0].lower()
            if k == "begin":
                cur = {"line": i, "dof": ()}
            elif k == "end":
                if cur is None:
                    raise InputError(f"{path}: line {i}: 'end' without 'begin' in :bonedata")
                raw_bones.append(cur)
                cur = None
            elif cur is None:
                raise InputError(f"{path}: line {i}: '{tok[0]}' outside a begin/end block in :bonedata")
            elif k == "name":
                cur["name"] = tok[1] if len(tok) > 1 else ""
            elif k == "direction":
                cur["direction"] = _floats(tok[1:], path, i, "direction", 3)
            elif k == "length":
                cur["length"] = float(_floats(tok[1:], path, i, "length", 1)[0])
            elif k == "axis":
                cur["axis"] = _floats(tok[1:], path, i, "axis", 3)
                cur["axis_order"] = _order(tok[4] if len(tok) > 4 else "XYZ", path, i, "axis")
            elif k == "dof":
                dof = tuple(t.lower() for t in tok[1:])
                bad = [t for t in dof if t not in ROT_DOFS]
                if bad:
                    raise InputError(
                        f"{path}: line {i}: bone '{cur.get('name', '?')}': dof '{bad[0]}' is not supported "
                        f"(supported: rx ry rz; translation/length dofs are not implemented)"
                    )
                if len(set(dof)) != len(dof):
                    raise InputError(f"{path}: line {i}: bone '{cur.get('name', '?')}': repeated dof in '{line}'")
                cur["dof"] = dof
            # id, limits, bodymass, cofmass and limit continuation lines are ignored
        elif section == "hierarchy":
            k = tok[0].lower()
            if k in ("begin", "end"):
                continue
            hierarchy.append((i, tok))
    if cur is not None:
        raise InputError(f"{path}: line {cur['line']}: bone block has no 'end'")
    if not seen_bonedata or not raw_bones:
        raise InputError(f"{path}: not an ASF file (no ':bonedata' bones found)")
    by_name: dict[str, dict] = {}
    for b in raw_bones:
        n = b.get("name")
        if not n:
            raise InputError(f"{path}: line {b['line']}: bone has no 'name'")
        if n in by_name or n == "root":
            raise InputError(f"{path}: line {b['line']}: bone name '{n}' is used twice (or is 'root')")
        for req in ("direction", "length"):
            if req not in b:
                raise InputError(f"{path}: line {b['line']}: bone '{n}' has no '{req}'")
        d = b["direction"]
        nd = float(np.linalg.norm(d))
        if b["length"] > 0 and nd < 1e-12:
            raise InputError(f"{path}: line {b['line']}: bone '{n}': direction is the zero vector")
        b["direction"] = d / nd if nd > 0 else d
        by_name[n] = b
    parent: dict[str, str] = {}
    for i, tok in hierarchy:
        p, kids = tok[0], tok[1:]
        if p != "root" and p not in by_name:
            raise InputError(f"{path}: line {i}: hierarchy names unknown bone '{p}'; bones: {', '.join(by_name)}")
        for c in kids:
            if c not in by_name:
                raise InputError(f"{path}: line {i}: hierarchy names unknown bone '{c}'; bones: {', '.join(by_name)}")
            if c in parent:
                raise InputError(f"{path}: line {i}: bone '{c}' has two parents ('{parent[c]}' and '{p}')")
            parent[c] = p
    # order parents before children (breadth-first from the root)
    children: dict[str, list[str]] = {}
    for c, p in parent.items():
        children.setdefault(p, []).append(c)
    order, frontier = [], ["root"]
    while frontier:
        nxt = []
        for p in frontier:
            for c in children.get(p, []):
                order.append(c)
                nxt.append(c)
        frontier = nxt
    missing = [n for n in by_name if n not in order]
    if missing:
        raise InputError(f"{path}: bones not connected to the root in :hierarchy: {', '.join(missing)}")
    bones = {}
    for n in order:
        b = by_name[n]
        bones[n] = AsfBone(
            n, parent[n], b["direction"], b["length"], b.get("axis", np.zeros(3)), b.get("axis_order", "XYZ"), b["dof"]
        )
    return AsfSkeleton(str(path), name, length_unit, angle_unit, root_order, root_axis, root_pos, root_ori, bones)


# --------------------------------------------------------------------------- AMC
_FRAME_LINE = re.compile(rb"^[ \t]*\d+[ \t\r]*$", re.M)


#: bytes of AMC text parsed at once by :func:`iter_amc` (~1 kB per CMU frame: ~16k frames); the
#: vectorised parser needs ~10x a block's bytes while it runs, so this bounds its memory
AMC_BLOCK_BYTES = 16 << 20


def count_amc_frames(path) -> int:
    """Number of frames in an AMC file (a light scan: counts the frame-number lines, a block
    of the file at a time)."""
    n = 0
    with open(path, "rb") as f:
        carry = b""
        while True:
            data = f.read(AMC_BLOCK_BYTES)
            buf = carry + data
            if not data:
                return n + len(_FRAME_LINE.findall(buf))
            cut = buf.rfind(b"\n") + 1  # whole lines only: a frame line is never split
            n += len(_FRAME_LINE.findall(buf, 0, cut)) if cut else 0
            carry = buf[cut:]


def _amc_header(path: Path, f, asf: AsfSkeleton) -> tuple[bytes, str, int]:
    """Read up to the first frame-number line: ``(bytes read after it, angle unit, 1-based
    file line of that frame line)``."""
    head = b""
    while True:
        data = f.read(1 << 16)
        head += data
        m = _FRAME_LINE.search(head)
        if m is not None and (not data or head.find(b"\n", m.end()) >= 0):  # a whole line, not a cut one
            break
        if not data:
            raise InputError(f"{path}: no frames found (expected a frame-number line such as '1')")
    header = head[: m.start()]
    angle_unit = asf.angle_unit
    for hl in header.splitlines():
        h = hl.strip().upper()
        if h == b":DEGREES":
            angle_unit = "deg"
        elif h == b":RADIANS":
            angle_unit = "rad"
    return head[m.start() :], angle_unit, header.count(b"\n") + 1


def read_amc(path, asf: AsfSkeleton) -> AmcMotion:
    """Parse an AMC file against its ASF (the whole file at once; :func:`iter_amc` reads it a
    block of frames at a time with the same rules and the same numbers).

    Every frame must list every bone of the ASF that has dof (and the root) exactly once, with
    exactly as many values as channels; otherwise :class:`InputError` names the file, the line,
    the frame and the bone.  Parsing is vectorised (no Python loop over frames).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such AMC file")
    with open(path, "rb") as f:
        body, angle_unit, line0 = _amc_header(path, f, asf)
        body += f.read()
    return _parse_amc_block(path, asf, body, angle_unit, line0, 0, None, True)


def iter_amc(path, asf: AsfSkeleton, block_bytes: int = AMC_BLOCK_BYTES, on_bytes=None):
    """The frames of an AMC file as consecutive :class:`AmcMotion` blocks of whole frames
    (about ``block_bytes`` of text each), so that the text is never held whole: the rules,
    the messages (file line, frame number) and the values are those of :func:`read_amc`
    (concatenating the blocks gives its arrays bit for bit).  ``on_bytes(n)``: called before
    each block is yielded with the bytes of the file parsed so far (for a progress bar)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such AMC file")
    with open(path, "rb") as f:
        buf, angle_unit, line0 = _amc_header(path, f, asf)
        frame0 = 0
        total = lambda: count_amc_frames(path)  # only for the text of an error
        eof = False
        while True:
            if not eof and len(buf) < block_bytes:
                data = f.read(block_bytes - len(buf) + (1 << 16))
                eof = not data
                buf += data
                if not eof:
                    continue
            cut = len(buf)
            if not eof:  # the block ends before the last frame-number line in it
                cut = 0
                back = 1 << 16
                while cut == 0 and back < 2 * len(buf):
                    ms = list(_FRAME_LINE.finditer(buf, max(1, len(buf) - back)))
                    cut = ms[-1].start() if ms else 0
                    back *= 4
                if cut == 0:  # one frame longer than the block: read on
                    data = f.read(block_bytes)
                    eof = not data
                    buf += data
                    continue
            block, buf = buf[:cut], buf[cut:]
            m = _parse_amc_block(path, asf, block, angle_unit, line0, frame0, total, eof and not buf)
            line0 += block.count(b"\n")
            frame0 += m.n_frames
            if on_bytes is not None:
                on_bytes(f.tell() - len(buf))
            if m.n_frames:
                yield m
            if eof and not buf:
                return


def _parse_amc_block(path, asf, body: bytes, angle_unit, line0: int, frame0: int, total, last: bool) -> AmcMotion:
    """Parse ``body``: whole frames of an AMC file starting at a frame-number line, which is
    file line ``line0`` and the file's frame ``frame0 + 1``; ``total()`` gives the file's frame
    count for messages (None: this block is the whole file); ``last``: no frame follows."""
    buf, line_no, n_tok, fs, fe = scan_lines(body)
    fc = buf[fs]
    is_frame = (fc >= 48) & (fc <= 57)  # a line starting with a digit is a frame number
    chans = asf.channels()
    owners = list(chans)
    code = np.full(line_no.size, -2, dtype=np.int64)
    named = ~is_frame
    code[named] = token_codes(buf, fs[named], fe[named], owners)
    frame_of = np.cumsum(is_frame) - 1
    F = int(is_frame.sum())
    n_all = (lambda: F) if total is None else total
    first_token = lambda i: body[fs[i] : fe[i]].decode("latin-1")

    def at(i, msg):  # i = index into the scanned lines
        return InputError(
            f"{path}: line {int(line_no[i]) + line0} (frame {int(frame_of[i]) + 1 + frame0} of {n_all()}): {msg}"
        )

    bad = np.flatnonzero(code == -1)
    if bad.size:
        i = bad[0]
        raise at(
            i,
            f"bone '{first_token(i)}' is not in the ASF {Path(asf.path).name} "
            f"(bones with motion there: {', '.join(owners)})",
        )
    bad = np.flatnonzero(is_frame & (n_tok != 1))
    if bad.size:
        i = bad[0]
        raise at(i, f"a frame-number line must hold only the number, got {int(n_tok[i])} tokens")
    nd = np.array([len(chans[o]) for o in owners] + [0, 0])  # codes -2 -> index -2 (unused)
    n_num = np.where(is_frame, 1, n_tok - 1)
    expect = np.where(is_frame, 1, nd[code])
    bad = np.flatnonzero(n_num != expect)
    if bad.size:
        i = bad[0]
        o = owners[code[i]]
        raise at(
            i,
            f"bone '{o}' expects {len(chans[o])} values ({' '.join(chans[o])}), got {int(n_num[i])}"
            + (" (truncated line?)" if n_num[i] < len(chans[o]) else ""),
        )
    for k, o in enumerate(owners):
        sel = code == k
        cnt = np.bincount(frame_of[sel], minlength=F)
        if np.any(cnt != 1):
            f = int(np.flatnonzero(cnt != 1)[0])
            fl = np.flatnonzero(is_frame)[f]
            what = "is missing" if cnt[f] == 0 else f"appears {int(cnt[f])} times"
            trunc = " (truncated frame?)" if cnt[f] == 0 and f == F - 1 and last else ""
            raise InputError(
                f"{path}: frame {f + 1 + frame0} of {n_all()} (line {int(line_no[fl]) + line0}): bone '{o}' {what}{trunc}"
            )
    vals = parse_numbers(blank_spans(buf, fs[named], fe[named]), int(n_num.sum()))
    if vals is None:
        lines = body.split(b"\n")
        sub = [lines[int(n)] for n in line_no]
        hit = first_bad_number(sub, list(~is_frame))
        if hit is None:  # pragma: no cover - counts already checked
            raise InputError(f"{path}: could not parse the motion values")
        raise at(hit[0], f"'{hit[1]}' is not a number")
    off = np.cumsum(n_num) - n_num
    frame_numbers = vals[off[is_frame]].astype(np.int64)
    values = {}
    for k, o in enumerate(owners):
        sel = np.flatnonzero(code == k)
        n = len(chans[o])
        arr = np.empty((F, n))
        arr[frame_of[sel]] = vals[off[sel][:, None] + np.arange(n)]
        values[o] = arr
        _check_amc_values(path, o, chans[o], arr, angle_unit, frame_numbers)
    return AmcMotion(str(path), frame_numbers, values, angle_unit)


#: largest plausible |angle| of an AMC rotation channel, degrees (radians files: the same angle);
#: translations are checked as world positions (``WORLD_BOUND_MM``) by ``import_mocap``
ANGLE_BOUND_DEG = 1e5


def _check_amc_values(path, bone, chans, arr, angle_unit, frame_numbers) -> None:
    """Refuse non-finite values and rotations beyond :data:`ANGLE_BOUND_DEG`, naming the file,
    the frame (as numbered in the file), the bone and the channel."""
    if arr.size == 0:
        return
    bound = ANGLE_BOUND_DEG if angle_unit == "deg" else np.deg2rad(ANGLE_BOUND_DEG)
    rot = np.array([c.startswith("r") for c in chans])
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(arr) | (rot[None, :] & (np.abs(arr) > bound))
    if bad.any():
        f, k = (int(x) for x in np.argwhere(bad)[0])
        raise InputError(
            f"{path}: frame {int(frame_numbers[f])}, bone '{bone}', channel {chans[k]}: value {arr[f, k]:g} is not "
            f"plausible (rotations within +-{ANGLE_BOUND_DEG:g} degrees, finite values; {int(bad.sum())} such "
            f"value(s); see data_specs/mocap.md)"
        )


# --------------------------------------------------------------------------- FK
def _euler(order: str, values: np.ndarray) -> np.ndarray:
    """``values (F, k)`` radians about the axes in ``order`` (first applied first) -> ``(F, 3, 3)``."""
    mats = [axis_rotation(a, values[:, n]) for n, a in enumerate(order)]
    return matmul_chain(mats[::-1])


def _scale(unit: str) -> float:
    return np.pi / 180.0 if unit == "deg" else 1.0


def forward_kinematics(asf: AsfSkeleton, motion: AmcMotion, points=None) -> dict[str, np.ndarray]:
    """Positions ``{name: (F, 3)}`` in the ASF length unit (see the module docstring).

    ``points``: names among ``asf.point_names`` ('root' = root position, a bone = its END
    point); ``None`` = all.  Only the bones on the paths to the requested points are computed.
    """
    names = asf.point_names if points is None else tuple(points)
    unknown = [p for p in names if p not in asf.point_names]
    if unknown:
        raise InputError(f"{asf.path}: unknown bone '{unknown[0]}'; valid: {', '.join(asf.point_names)}")
    F = motion.n_frames
    ang = _scale(motion.angle_unit)
    axis_ang = _scale(asf.angle_unit)
    root_vals = motion.values["root"]
    ch = {c: root_vals[:, n] for n, c in enumerate(asf.root_order)}
    pos = {"root": np.stack([ch.get(t, np.full(F, asf.root_position[k])) for k, t in enumerate(TRANS_DOFS)], -1)}
    rot_vals = np.stack([ch.get("r" + a.lower(), np.zeros(F)) for a in asf.root_axis], -1) * ang
    C = _euler(asf.root_axis, asf.root_orientation[None, :] * axis_ang)
    rot = {"root": C @ _euler(asf.root_axis, rot_vals) @ np.swapaxes(C, 1, 2)}
    need = set()
    for p in names:
        need.update(asf.ancestors(p))
    for b in asf.bones.values():  # parents before children
        if b.name not in need:
            continue
        Rp = rot[b.parent]
        if b.dof:
            C = _euler(b.axis_order, b.axis[None, :] * axis_ang)
            M = _euler("".join(d[1] for d in b.dof), motion.values[b.name] * ang)
            R = Rp @ (C @ M @ np.swapaxes(C, 1, 2))
        else:
            R = Rp
        rot[b.name] = R
        pos[b.name] = pos[b.parent] + b.length * (R @ b.direction)
    return {p: pos[p] for p in names}
