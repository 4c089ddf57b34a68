"""BVH (Biovision hierarchy) reader and forward kinematics, vectorised over frames.

What is read (see ``data_specs/mocap.md``):

- ``HIERARCHY``: ``ROOT`` / ``JOINT name`` blocks with ``OFFSET x y z`` and
  ``CHANNELS n c1 .. cn`` (any of ``Xposition Yposition Zposition Xrotation Yrotation
  Zrotation``, in any order, on any joint), and ``End Site`` blocks (an ``OFFSET`` only).
- ``MOTION``: ``Frames: N``, ``Frame Time: dt`` (seconds), then N lines with one value per
  channel, in the order the channels were declared walking the hierarchy.

Point names: a JOINT is named as in the file and stands for its ORIGIN; an End Site is
named ``"<joint>/End Site"`` after the joint that holds it (a second End Site of the same
joint would be ``"<joint>/End Site 2"``).

Forward kinematics (column vectors, angles in degrees)::

    R_local(j) = R_{c_1}(v_1) @ R_{c_2}(v_2) @ ...   # rotation channels in listed order
    t(j)       = OFFSET(j), with each component replaced by the matching position channel
    R(j)       = R(parent) @ R_local(j)               # root: R(root) = R_local(root)
    p(j)       = p(parent) + R(parent) @ t(j)         # root: p(root) = t(root)

BVH declares no length unit: positions come out in the file's unit; the caller names it
(``import_mocap(units=...)``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._mocap_common import axis_rotation, first_bad_number, parse_numbers, scan_lines

CHANNELS = ("xposition", "yposition", "zposition", "xrotation", "yrotation", "zrotation")
END_SITE = "End Site"
_MOTION = re.compile(rb"^[ \t]*MOTION[ \t\r]*$", re.M)


@dataclass(frozen=True, eq=False)
class BvhJoint:
    """One joint (or End Site): ``offset (3,)`` in file units, ``channels`` as declared
    (lower case), ``first_channel`` = its first column in the motion array."""

    name: str
    parent: int
    offset: np.ndarray
    channels: tuple[str, ...]
    first_channel: int
    end_site: bool = False


@dataclass(eq=False)
class Bvh:
    """A parsed BVH file: ``joints`` (parents first), ``motion (F, C)``, ``frame_time`` s."""

    path: str
    joints: list[BvhJoint]
    motion: np.ndarray
    frame_time: float

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        """``1 / frame_time``, snapped to the nearest integer when within 0.01 fps."""
        f = 1.0 / self.frame_time
        return float(round(f)) if abs(f - round(f)) < 0.01 else f

    @property
    def point_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    def index(self, name: str) -> int:
        try:
            return self.point_names.index(name)
        except ValueError:
            raise InputError(f"{self.path}: unknown joint '{name}'; valid: {', '.join(self.point_names)}") from None


def _header(path: Path):
    data = path.read_bytes()
    m = _MOTION.search(data)
    k = m.start() if m else -1
    if not data.lstrip().upper().startswith(b"HIERARCHY"):
        raise InputError(f"{path}: not a BVH file (it does not start with HIERARCHY)")
    if k < 0:
        raise InputError(f"{path}: no MOTION section")
    return data, k


def count_bvh_frames(path) -> int:
    """Frame count declared by ``Frames:`` (light: does not parse the motion)."""
    path = Path(path)
    data, k = _header(path)
    for line in data[k : k + 400].splitlines()[1:3]:
        t = line.decode("latin-1").split()
        if t and t[0].lower() == "frames:":
            try:
                return int(t[1])
            except (IndexError, ValueError):
                raise InputError(
                    f"{path}: line 'Frames:': expected a whole number of frames, got {' '.join(t[1:])!r}"
                ) from None
    raise InputError(f"{path}: MOTION section has no 'Frames:' line")


def read_bvh(path) -> Bvh:
    """Parse a BVH file; every motion line must hold exactly one value per channel."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such BVH file")
    data, k = _header(path)
    joints, n_ch, n_frames, frame_time, body_start, body_line0 = _read_head(path, data, k)
    body = data[body_start:]
    motion = _parse_motion(path, body, body_line0, n_ch, 0)
    if len(motion) != n_frames:
        raise InputError(f"{path}: 'Frames: {n_frames}' but the MOTION section holds {len(motion)} frames")
    _check_channel_values(path, joints, motion)
    return Bvh(str(path), joints, motion, frame_time)


#: bytes of BVH motion text parsed at once by :func:`iter_bvh`
BVH_BLOCK_BYTES = 16 << 20


def iter_bvh(path, block_bytes: int = BVH_BLOCK_BYTES, on_bytes=None):
    """The frames of a BVH file as consecutive :class:`Bvh` blocks (the same joints, ``motion``
    a block of about ``block_bytes`` of text, whole lines), so that the text is never held whole;
    the rules, messages and values are those of :func:`read_bvh` (the ``Frames:`` count is
    checked once the last block is read).  ``on_bytes(n)``: as :func:`~ppp_toolkit.io.asf.iter_amc`'s."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such BVH file")
    with open(path, "rb") as f:
        data = b""
        while True:  # the hierarchy and the three MOTION lines
            more = f.read(1 << 16)
            data += more
            m = _MOTION.search(data)
            if m is not None and data.count(b"\n", m.start()) >= 3 or not more:
                break
        if not data.lstrip().upper().startswith(b"HIERARCHY"):
            raise InputError(f"{path}: not a BVH file (it does not start with HIERARCHY)")
        if m is None:
            raise InputError(f"{path}: no MOTION section")
        joints, n_ch, n_frames, frame_time, body_start, line0 = _read_head(path, data, m.start())
        buf, frame0, eof = data[body_start:], 0, False
        while True:
            if not eof:
                more = f.read(max(block_bytes - len(buf), 1 << 16))
                eof = not more
                buf += more
            cut = len(buf) if eof else buf.rfind(b"\n") + 1
            if cut == 0 and not eof:
                continue
            block, buf = buf[:cut], buf[cut:]
            motion = _parse_motion(path, block, line0, n_ch, frame0)
            _check_channel_values(path, joints, motion, frame0)
            line0 += block.count(b"\n")
            frame0 += len(motion)
            if on_bytes is not None:
                on_bytes(f.tell() - len(buf))
            if len(motion):
                yield Bvh(str(path), joints, motion, frame_time)
            if eof and not buf:
                break
    if frame0 != n_frames:
        raise InputError(f"{path}: 'Frames: {n_frames}' but the MOTION section holds {frame0} frames")


def _read_head(path: Path, data: bytes, k: int):
    """The HIERARCHY (``data[:k]``) and the ``Frames:`` / ``Frame Time:`` lines after MOTION ->
    ``(joints, n_channels, n_frames, frame_time, body_start, body_line0)``: the motion lines
    begin at byte ``body_start`` of ``data``, file line ``body_line0``."""
    head = data[:k].decode("latin-1").splitlines()
    joints: list[BvhJoint] = []
    stack: list[int] = []  # joint index of each open '{'
    pending = None  # (name, parent, end_site, line) declared but not yet opened
    offsets: dict[int, np.ndarray] = {}
    chans: dict[int, tuple[str, ...]] = {}
    n_ch = 0
    names_seen: dict[str, int] = {}
    raw: list[dict] = []
    for i, line in enumerate(head, start=1):
        tok = line.split()
        if not tok:
            continue
        key = tok[0].upper()
        if key == "HIERARCHY":
            continue
        if key in ("ROOT", "JOINT"):
            if (key == "ROOT") != (not stack):
                raise InputError(
                    f"{path}: line {i}: {tok[0]} {'outside' if key == 'JOINT' else 'inside'} the hierarchy"
                )
            if key == "ROOT" and raw:
                raise InputError(f"{path}: line {i}: only one ROOT is supported")
            name = " ".join(tok[1:]).rstrip("{").strip()
            if not name:
                raise InputError(f"{path}: line {i}: {tok[0]} without a name")
            if name in names_seen:
                raise InputError(f"{path}: line {i}: joint name '{name}' is used twice")
            names_seen[name] = 1
            pending = dict(name=name, parent=stack[-1] if stack else -1, end=False, line=i)
            if tok[-1] == "{":
                tok = ["{"]
                key = "{"
            else:
                continue
        if key == "END":
            if not stack:
                raise InputError(f"{path}: line {i}: End Site outside a joint")
            p = stack[-1]
            base = raw[p]["name"] + "/" + END_SITE
            n = sum(1 for r in raw if r["end"] and r["parent"] == p)
            pending = dict(name=base if n == 0 else f"{base} {n + 1}", parent=p, end=True, line=i)
            if tok[-1] == "{":
                key = "{"
            else:
                continue
        if key == "{":
            if pending is None:
                raise InputError(f"{path}: line {i}: '{{' without a ROOT, JOINT or End Site before it")
            raw.append(pending)
            stack.append(len(raw) - 1)
            pending = None
        elif key == "}":
            if not stack:
                raise InputError(f"{path}: line {i}: unbalanced '}}'")
            j = stack.pop()
            if j not in offsets:
                raise InputError(f"{path}: line {raw[j]['line']}: '{raw[j]['name']}' has no OFFSET")
        elif key == "OFFSET":
            if not stack:
                raise InputError(f"{path}: line {i}: OFFSET outside a joint")
            try:
                offsets[stack[-1]] = np.array([float(t) for t in tok[1:4]])
            except ValueError:
                raise InputError(f"{path}: line {i}: OFFSET expects 3 numbers, got '{' '.join(tok[1:])}'") from None
            if len(tok) < 4:
                raise InputError(f"{path}: line {i}: OFFSET expects 3 numbers, got {len(tok) - 1}")
        elif key == "CHANNELS":
            if not stack or raw[stack[-1]]["end"]:
                raise InputError(f"{path}: line {i}: CHANNELS outside a joint (or inside an End Site)")
            try:
                n = int(tok[1])
            except (IndexError, ValueError):
                raise InputError(f"{path}: line {i}: CHANNELS expects a count then the channel names") from None
            cs = tuple(t.lower() for t in tok[2:])
            if len(cs) != n:
                raise InputError(f"{path}: line {i}: CHANNELS declares {n} channels but names {len(cs)}")
            bad = [c for c in cs if c not in CHANNELS]
            if bad or len(set(cs)) != len(cs):
                raise InputError(
                    f"{path}: line {i}: unknown or repeated channel '{(bad or cs)[0]}' "
                    "(valid: Xposition Yposition Zposition Xrotation Yrotation Zrotation)"
                )
            chans[stack[-1]] = cs
        else:
            raise InputError(f"{path}: line {i}: unexpected '{tok[0]}' in HIERARCHY")
    if stack or pending is not None:
        raise InputError(f"{path}: HIERARCHY ends with an unclosed block")
    if not raw:
        raise InputError(f"{path}: HIERARCHY declares no ROOT")
    for j, r in enumerate(raw):
        cs = chans.get(j, ())
        joints.append(BvhJoint(r["name"], r["parent"], offsets[j], cs, n_ch, r["end"]))
        n_ch += len(cs)
    # ---- MOTION
    lead = len(data[k:]) - len(data[k:].lstrip(b" \t"))
    rest = data[k + lead :]
    lines = rest.split(b"\n", 3)
    line_k = data[:k].count(b"\n") + 1  # file line of 'MOTION'
    n_frames, frame_time = None, None
    for off, ln in enumerate(lines[1:3], start=1):
        t = ln.decode("latin-1").replace(":", ": ").split()
        try:
            if t[:1] == ["Frames:"]:
                n_frames = int(t[1])
            elif t[:2] == ["Frame", "Time:"]:
                frame_time = float(t[2])
        except (IndexError, ValueError):
            raise InputError(f"{path}: line {line_k + off}: cannot read '{ln.decode('latin-1').strip()}'") from None
    if n_frames is None or frame_time is None or len(lines) < 4:
        raise InputError(f"{path}: line {line_k}: MOTION must be followed by 'Frames: N' and 'Frame Time: dt' lines")
    if frame_time <= 0:
        raise InputError(f"{path}: line {line_k + 2}: Frame Time must be > 0, got {frame_time}")
    body_start = k + lead + sum(len(x) + 1 for x in lines[:3])
    return joints, n_ch, n_frames, frame_time, body_start, line_k + 3


def _parse_motion(path, body: bytes, body_line0: int, n_ch: int, frame0: int) -> np.ndarray:
    """Motion lines ``body`` (whole lines; file line ``body_line0``, frame ``frame0 + 1``) ->
    ``(F, n_ch)``: every line must hold exactly ``n_ch`` numbers."""
    _, line_no, n_tok, _, _ = scan_lines(body)
    bad = np.flatnonzero(n_tok != n_ch)
    if bad.size:
        i = bad[0]
        raise InputError(
            f"{path}: line {int(line_no[i]) + body_line0} (frame {i + 1 + frame0}): expected {n_ch} channel "
            f"values, got {int(n_tok[i])}"
        )
    F = int(line_no.size)
    vals = parse_numbers(body, F * n_ch)
    if vals is None:
        blines = body.split(b"\n")
        hit = first_bad_number([blines[int(n)] for n in line_no], [False] * line_no.size)
        i = hit[0] if hit else 0
        raise InputError(
            f"{path}: line {int(line_no[i]) + body_line0} (frame {i + 1 + frame0}): '{hit[1] if hit else '?'}' "
            "is not a number"
        )
    return vals.reshape(F, n_ch)


#: largest plausible |angle| of a BVH rotation channel, degrees (a corrupt value such as 1e30
#: would give a meaningless rotation); translation channels are checked as world positions
#: (``WORLD_BOUND_MM``) after the unit is known, by :func:`ppp_toolkit.io.mocap.import_mocap`
ANGLE_BOUND_DEG = 1e5


def _check_channel_values(path, joints, motion, frame0: int = 0) -> None:
    """Refuse non-finite channel values and rotation angles beyond :data:`ANGLE_BOUND_DEG`,
    naming the file, the frame, the joint and the channel."""
    if motion.size == 0:
        return
    rot = np.zeros(motion.shape[1], bool)
    owner = [("", "")] * motion.shape[1]
    for jt in joints:
        for n, c in enumerate(jt.channels):
            rot[jt.first_channel + n] = c.endswith("rotation")
            owner[jt.first_channel + n] = (jt.name, c)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(motion) | (rot[None, :] & (np.abs(motion) > ANGLE_BOUND_DEG))
    if bad.any():
        f, k = (int(x) for x in np.argwhere(bad)[0])
        name, ch = owner[k]
        raise InputError(
            f"{path}: MOTION frame {f + 1 + frame0}, joint '{name}', channel {ch}: value {motion[f, k]:g} is not plausible "
            f"(rotations within +-{ANGLE_BOUND_DEG:g} degrees, finite values; {int(bad.sum())} such value(s); "
            f"see data_specs/mocap.md)"
        )


def forward_kinematics(bvh: Bvh, points=None) -> dict[str, np.ndarray]:
    """Positions ``{name: (F, 3)}`` (file units) of joint origins / End Sites.

    ``points``: names among ``bvh.point_names`` (``None`` = all).  Only the joints on the paths
    to the requested points are computed; rotations for all frames at once.
    """
    names = bvh.point_names if points is None else tuple(points)
    idx = [bvh.index(n) for n in names]
    need = set()
    for j in idx:
        while j >= 0 and j not in need:
            need.add(j)
            j = bvh.joints[j].parent
    F = bvh.n_frames
    rot: dict[int, np.ndarray] = {}
    pos: dict[int, np.ndarray] = {}
    for j, jt in enumerate(bvh.joints):  # parents come first
        if j not in need:
            continue
        cols = {c: bvh.motion[:, jt.first_channel + n] for n, c in enumerate(jt.channels)}
        t = np.stack([cols.get(a + "position", np.full(F, jt.offset[n])) for n, a in enumerate("xyz")], -1)
        R = None
        for c in jt.channels:
            if c.endswith("rotation"):
                r = axis_rotation(c[0], np.deg2rad(cols[c]))
                R = r if R is None else R @ r
        if jt.parent < 0:
            pos[j] = t
            rot[j] = R if R is not None else np.broadcast_to(np.eye(3), (F, 3, 3))
        else:
            Rp = rot[jt.parent]
            pos[j] = pos[jt.parent] + np.einsum("fij,fj->fi", Rp, t)
            rot[j] = Rp if R is None else Rp @ R
    return {n: pos[j] for n, j in zip(names, idx)}
