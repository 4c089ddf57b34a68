"""Holistic triangulation (HT): the DLT data term plus a multi-hop KCS/PCA pose prior.

Wan et al., "Holistic Triangulation" (the paper this toolkit implements) solves, per frame,
the closed-form least-squares problem

    (AᵀA + Σ_s λ_s H_sᵀH_s) Y = Σ_s λ_s H_sᵀH_s (Y_root + Y_mean) - AᵀB,
    H_s = G_s N_s C_s,   N_s = I - M_sᵀ M_s,

i.e. it minimises ``|A Y + B|² + Σ_s λ_s |H_s (Y - Y_root - Y_mean)|²`` where ``A, B``
are the stacked DLT rows of every joint and view, ``C_s`` (``kron(C_s, I3)``) maps the pose
to its hop-``s`` KCS features, ``M_s (D_s, 3K_s)`` are the hop's leading principal
directions (``N_s`` projects onto their orthogonal complement), and ``G_s``
(``kron(G_s, I3)``) maps feature residuals back to joints.

How this module evaluates it
----------------------------
*The prior lives in the canonical body frame.*  Frame ``f``'s orientation ``R_f`` (world ->
canonical, rows = canonical axes; :func:`ppp_toolkit.priors.canonical.canonical_rotations`
of the AT pose: yaw from hips *and* shoulders about the world up) rotates every joint.
With the change of variables ``Z_j = R_f Y_j`` (per joint) the prior term becomes a
*fixed* quadratic, the same for every frame::

    Σ_s λ_s |H_s Z - c_s|²,   c_s = G_s N_s μ_s,   P = Σ_s λ_s H_sᵀ H_s   (3J × 3J),

where ``μ_s`` is the hop's mean feature (so ``H_s Y_mean = c_s``), while the data term
stays block-diagonal: joint ``j`` contributes ``R_f A_j R_fᵀ`` (3×3) and ``R_f g_j``.  The
per-frame system ``(D_f + P) Z = b_f`` (``D_f`` block-diagonal) is solved for a block of
frames at once by conjugate gradients (:func:`solve_system`; frames on the last axis, so a
step is one ``(3J×3J) @ (3J×Fb)`` GEMM plus per-joint 3×3 products), started from the AT
pose and preconditioned by the exact per-frame inverse of the 3×3 diagonal blocks of
``D_f + P`` (condition numbers 2.4-3.6 on real data, ~12 steps to 1e-7 mm), with a dense
``numpy.linalg.solve`` for the few frames not converged by then: the result is the
solution of the linear system to ``tol`` (tested against the direct least-squares solve of
the stacked objective).  The output moves with any rigid motion of the world (``R_f``
does; tested).

*Rooting.*  ``rooting="at"`` is the paper's: ``Y_root`` is the AT pelvis (``Z_root =
R_f Y_root^AT``), so hop 0 pulls the body towards the mean pose placed at the AT root,
``r_0 = N_0 (Z - 1⊗Z_root - μ_0)``.  ``rooting="self"`` applies the prior to ``Y`` minus
its *own* pelvis: ``H_s = G_s N_s C_s T`` with ``T = I - 1⊗e_rootᵀ`` (still linear, still
closed form, translation-free).  Hops ``s >= 1`` are translation invariant (``C_s T =
C_s``), so the two differ only in hop 0.

Vector layout: joint-major ``vec(Y)`` = ``(J, 3)`` flattened row-major
``[x0, y0, z0, x1, ...]`` for every public matrix (``P``, ``H_s``); the solver works
internally in coordinate-major order ``[x0..x_{J-1}, y0.., z0..]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..skeleton import Skeleton
from .dlt import adjugate_sym3

ROOTINGS = ("self", "at")


@dataclass
class HolisticModel:
    """The fixed (frame-independent) part of the HT system.

    Attributes (``n = 3J``, joint-major):
        skeleton, hops, dims, lambdas, rooting: the configuration.
        H: ``{hop: (n, n)}`` ``H_s`` (``G_s N_s C_s`` or ``G_s N_s C_s T``).
        c: ``{hop: (n,)}`` ``c_s = G_s N_s μ_s``.
        P: ``(n, n)`` ``Σ λ_s H_sᵀ H_s``.
        q: ``(n,)`` ``Σ λ_s H_sᵀ c_s`` (right-hand side of the prior).
        Proot: ``(n, 3)`` ``P kron(1_J, I3)``: the right-hand side's dependence on
            ``Z_root`` for ``rooting="at"`` (zero columns for ``"self"``).
    """

    skeleton: Skeleton
    hops: tuple
    dims: tuple
    lambdas: tuple
    rooting: str
    H: dict = field(default_factory=dict)
    c: dict = field(default_factory=dict)
    P: np.ndarray | None = None
    q: np.ndarray | None = None
    Proot: np.ndarray | None = None
    beta: float = 0.0

    def q_for(self, mean_pose: np.ndarray) -> np.ndarray:
        """``q (..., n)`` (joint-major) of the same model with every hop's mean replaced by the
        features of ``mean_pose (..., J, 3)`` (canonical frame, root-relative, mm): ``P vec(Z̄)``
        (each hop's target ``c_s = H_s vec(Z̄)``, and ``H_s`` is translation-free for
        ``rooting="self"``; for ``"at"`` ``Z̄`` must have its root at 0).  One row per pose
        of a batch (e.g. one per sequence)."""
        Z = np.asarray(mean_pose, float)
        return Z.reshape(Z.shape[:-2] + (-1,)) @ self.P.T

    @property
    def n(self) -> int:
        return 3 * self.skeleton.n_joints

    @property
    def active(self) -> bool:
        return any(l > 0 for l in self.lambdas)

    def coordinate_major(self) -> dict:
        """The model in the solver's coordinate-major order ``[x0..x_{J-1}, y0.., z0..]``:
        ``perm`` (cm index -> jm index), ``P (3J, 3J)``, ``q (3, J)``, ``Proot (3, J, 3)``."""
        return self._cm()

    # coordinate-major copies used by the solver
    def _cm(self):
        if not hasattr(self, "_cm_cache"):
            J = self.skeleton.n_joints
            perm = (np.arange(3)[:, None] + 3 * np.arange(J)[None, :]).ravel()  # cm index -> jm index
            self._cm_cache = {
                "perm": perm,
                "P": np.ascontiguousarray(self.P[np.ix_(perm, perm)]),
                "q": self.q[perm].reshape(3, J),
                "Proot": self.Proot[perm].reshape(3, J, 3),
            }
        return self._cm_cache


def build_model(
    skeleton: Skeleton, pcas: dict, lambdas: dict, rooting: str = "self", beta: float = 0.0
) -> HolisticModel:
    """Build :class:`HolisticModel` from ``pcas {hop: HopPCA}`` (already truncated to ``D_s``)
    and ``lambdas {hop: λ_s}`` (``λ_s >= 0``).

    ``beta > 0`` adds the probabilistic-PCA penalty *inside* each hop's subspace (Tipping &
    Bishop 1999: a Gaussian with the component variances ``e_k``, noise variance ``σ²`` =
    the hop's ``noise_variance``): ``N_s`` becomes ``N_s + M_sᵀ diag(√(β σ²/e_k)) M_s``, so a
    move along component ``k`` costs ``β σ²/e_k`` of what the same move out of the subspace
    costs.  The subspace is then no longer free: a joint no view sees is held near the mean
    instead of being undetermined.  Still one fixed matrix: the solver is unchanged.
    """
    if rooting not in ROOTINGS:
        raise InputError(f"rooting: expected one of {', '.join(ROOTINGS)}, got '{rooting}'")
    beta = float(beta)
    if not np.isfinite(beta) or beta < 0:
        raise InputError(f"ppca_beta: expected a finite value >= 0, got {beta}")
    J = skeleton.n_joints
    n = 3 * J
    T = np.eye(n) - np.kron(np.ones((J, 1)) @ np.eye(J)[[skeleton.root]], np.eye(3))
    H, c = {}, {}
    P = np.zeros((n, n))
    q = np.zeros(n)
    hops = tuple(sorted(pcas))
    for s in hops:
        h = pcas[s]
        M = np.asarray(h.components, float)
        C3 = skeleton.C3(s)
        G3 = skeleton.G3(s)
        if M.shape[1] != C3.shape[0]:
            raise InputError(
                f"prior hop {s}: components have {M.shape[1]} features, skeleton '{skeleton.name}' "
                f"has {C3.shape[0]} (3K) -- the prior was fitted for another skeleton"
            )
        N = np.eye(M.shape[1]) - M.T @ M
        if beta > 0 and M.shape[0] > 0:
            ev = np.asarray(h.explained_variance, float)[: M.shape[0]]
            sigma2 = float(h.noise_variance or 0.0)
            with np.errstate(all="ignore"):
                w = np.where(ev > 0, np.sqrt(beta * sigma2 / ev), 0.0)
            N = N + (M.T * w) @ M
        Hs = G3 @ N @ C3
        if rooting == "self":
            Hs = Hs @ T
        cs = G3 @ N @ np.asarray(h.mean, float)
        H[s], c[s] = Hs, cs
        lam = float(lambdas.get(s, 0.0))
        P += lam * Hs.T @ Hs
        q += lam * Hs.T @ cs
    P = 0.5 * (P + P.T)
    Proot = P @ np.kron(np.ones((J, 1)), np.eye(3)) if rooting == "at" else np.zeros((n, 3))
    return HolisticModel(
        skeleton,
        hops,
        tuple(pcas[s].dim for s in hops),
        tuple(float(lambdas.get(s, 0.0)) for s in hops),
        rooting,
        H,
        c,
        P,
        q,
        Proot,
        beta,
    )


# ---------------------------------------------------------------------- rotations
def yaw_rotations(X: np.ndarray, skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Yaw of every frame in an up-aligned world (up = +z): ``cos, sin (F,)`` and ``own (F,)``.

    ``X (F, J, 3)`` poses whose world has ``+z`` up.  The body's x axis is the ground
    projection of ``(r_hip - l_hip) + (r_shoulder - l_shoulder)`` as in
    :func:`~ppp_toolkit.priors.canonical.canonical_rotations` (identical when all four
    joints exist); a frame missing one pair uses the other.  ``own`` is False for frames
    with neither pair: they take the yaw of the nearest frame that has one (earlier
    frames first), or yaw 0 if no frame has one.  ``R_f = [[c, s, 0], [-s, c, 0], [0, 0, 1]]``.
    """
    F = X.shape[0]
    hips = X[:, skeleton.fid("right_hip"), :2] - X[:, skeleton.fid("left_hip"), :2]
    sh = X[:, skeleton.fid("right_shoulder"), :2] - X[:, skeleton.fid("left_shoulder"), :2]
    hv = np.isfinite(hips).all(-1)
    sv = np.isfinite(sh).all(-1)
    across = np.where(hv[:, None], hips, 0.0) + np.where(sv[:, None], sh, 0.0)
    nrm = np.hypot(across[:, 0], across[:, 1])
    own = (hv | sv) & (nrm > 1e-9)
    with np.errstate(all="ignore"):
        c = across[:, 0] / nrm
        s = across[:, 1] / nrm
    if not own.all():
        if not own.any():
            return np.ones(F), np.zeros(F), own
        idx = np.arange(F)
        prev = np.maximum.accumulate(np.where(own, idx, -1))
        nxt = np.minimum.accumulate(np.where(own, idx, F)[::-1])[::-1]
        use = np.where(prev >= 0, prev, nxt)
        dprev = np.where(prev >= 0, idx - prev, F + 1)
        dnext = np.where(nxt < F, nxt - idx, F + 1)
        use = np.where(dnext < dprev, nxt, use)
        c, s = c[use], s[use]
    return c, s, own


def yaw_rotate(Z: np.ndarray, c: np.ndarray, s: np.ndarray, inverse: bool = False) -> np.ndarray:
    """Each frame's yaw ``R_f`` applied to planes ``(3, ..., Fb)`` (frames on the last axis):
    world -> canonical ``R_f Y`` (``inverse``: canonical -> world ``R_fᵀ Z``)."""
    out = np.empty_like(Z)
    if inverse:
        out[0] = c * Z[0] - s * Z[1]
        out[1] = s * Z[0] + c * Z[1]
    else:
        out[0] = c * Z[0] + s * Z[1]
        out[1] = c * Z[1] - s * Z[0]
    out[2] = Z[2]
    return out


def up_alignment(up) -> np.ndarray:
    """A rotation ``R_up (3, 3)`` whose third row is ``up`` (identity for ``up = +z``)."""
    u = np.asarray(up, float)
    u = u / np.linalg.norm(u)
    if np.allclose(u, [0, 0, 1], atol=1e-15):
        return np.eye(3)
    a = np.eye(3)[int(np.argmin(np.abs(u)))]
    e1 = np.cross(a, u)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    return np.stack([e1, e2, u])


def rotate_sym_planes(m: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Rotate normal planes ``m (9, J, Fb)`` (A's 6 entries, g's 3) by each frame's yaw
    ``R_f`` (``c, s (Fb,)``): ``A' = R A Rᵀ``, ``g' = R g``."""
    a, b, cc, d, e, f, g0, g1, g2 = m
    C2, S2, CS = c * c, s * s, c * s
    out = np.empty_like(m)
    out[0] = C2 * a + 2 * CS * b + S2 * d
    out[1] = CS * (d - a) + (C2 - S2) * b
    out[2] = c * cc + s * e
    out[3] = S2 * a - 2 * CS * b + C2 * d
    out[4] = c * e - s * cc
    out[5] = f
    out[6] = c * g0 + s * g1
    out[7] = c * g1 - s * g0
    out[8] = g2
    return out


# ---------------------------------------------------------------------- solver
@dataclass
class SolveStats:
    iterations: int = 0
    dense_frames: int = 0
    max_rel_residual: float = 0.0
    check: bool = False


_SYM = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_FULL = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])  # 6 unique entries -> full 3×3


def dense_matrix(A6: np.ndarray, Pcm: np.ndarray) -> np.ndarray:
    """Assemble ``D + P`` ``(Fb, 3J, 3J)`` (coordinate-major) from ``A6 (6, J, Fb)``."""
    _, J, Fb = A6.shape
    M = np.broadcast_to(Pcm, (Fb,) + Pcm.shape).copy()
    jj = np.arange(J)
    for k, (r, c) in enumerate(_SYM):
        M[:, r * J + jj, c * J + jj] += A6[k].T
        if r != c:
            M[:, c * J + jj, r * J + jj] += A6[k].T
    return M


def _inv_sym3(A6):
    """Inverse of symmetric 3×3 blocks ``A6 (6, ...)`` -> ``(6, ...)`` (adjugate; inf/NaN if singular)."""
    A00, A01, A02, A11, A12, A22, det = adjugate_sym3(*A6)
    with np.errstate(all="ignore"):
        inv = 1.0 / det
    return np.stack([A00 * inv, A01 * inv, A02 * inv, A11 * inv, A12 * inv, A22 * inv])


def _pblocks(Pcm, J):
    """The 3×3 diagonal blocks of ``Pcm`` as 6 entries per joint ``(6, J)``."""
    jj = np.arange(J)
    return np.stack([Pcm[r * J + jj, c * J + jj] for r, c in _SYM])


def solve_system(
    A6: np.ndarray,
    rhs: np.ndarray,
    Pcm: np.ndarray,
    x0: np.ndarray | None = None,
    tol: float = 1e-8,
    max_iter: int = 40,
    precond: str = "jacobi",
    dense_fraction: float = 0.01,
    fixed_iterations: int | None = None,
    stats: SolveStats | None = None,
) -> np.ndarray:
    """Solve ``(D + P) Z = rhs`` for a block of frames (frames on the last axis).

    ``A6 (6, J, Fb)`` block-diagonal data term (symmetric 3×3 per joint and frame),
    ``rhs (3, J, Fb)``, ``Pcm (3J, 3J)`` the fixed prior Hessian (coordinate-major), ``x0
    (3, J, Fb)`` start.  Preconditioned conjugate gradients, one frame per column;
    ``precond="jacobi"`` uses the exact inverse of the block diagonal of ``D + P`` (per
    joint 3×3, per frame), ``"fixed"`` the dense ``(mean D + P)⁻¹`` of the block.

    Convergence is measured in millimetres: a frame has converged when
    ``|r| <= tol * d̄`` with ``d̄ = tr(D + P) / 3J`` (so ``tol`` is roughly the size, in mm,
    of the remaining correction; independent of where the subject stands).  The iteration
    stops once at most ``dense_fraction`` of the frames (at least one) are above ``tol``,
    or after ``max_iter`` steps; those frames are then solved densely
    (``numpy.linalg.solve``), so every frame meets ``tol``.  ``fixed_iterations=k`` runs
    exactly ``k`` steps with no test and no dense solve (an equivariant approximation,
    used for the intermediate IRLS solves).  Returns ``Z (3, J, Fb)``.
    """
    _, J, Fb = rhs.shape
    n = 3 * J
    if Fb == 0:
        return rhs.copy()
    tmp = np.empty_like(rhs)  # scratch for the products (no temporaries inside the loop)
    tmp2 = tmp.reshape(n, Fb)
    if precond == "fixed":
        Abar = A6.mean(axis=2, keepdims=True)
        Minv = np.linalg.inv(dense_matrix(Abar, Pcm)[0])

        def apply_m(r, out):
            np.matmul(Minv, r.reshape(n, Fb), out=out.reshape(n, Fb))
            return out
    else:
        B33 = _inv_sym3(A6 + _pblocks(Pcm, J)[:, :, None])[_FULL]

        def apply_m(r, out):
            return np.einsum("abjf,bjf->ajf", B33, r, out=out)

    A33 = A6[_FULL]  # (3, 3, J, Fb): einsum on full blocks beats 15 ufunc calls

    def matvec(p, out):
        np.einsum("abjf,bjf->ajf", A33, p, out=out)
        np.matmul(Pcm, p.reshape(n, Fb), out=tmp2)
        out += tmp
        return out

    def dot(a, b):
        return np.einsum("if,if->f", a.reshape(n, Fb), b.reshape(n, Fb))

    x = np.zeros_like(rhs) if x0 is None else np.array(x0, dtype=rhs.dtype)
    dbar = (A6[0] + A6[3] + A6[5]).sum(0) / n + np.trace(Pcm) / n
    bn = np.where(dbar > 0, dbar * dbar, 1.0)
    q = np.empty_like(rhs)
    r = rhs - matvec(x, q)
    z = apply_m(r, np.empty_like(rhs))
    p = z.copy()
    rz = dot(r, z)
    tol2 = tol * tol
    rr = dot(r, r) if fixed_iterations is None else None
    budget = max(1, int(dense_fraction * Fb))
    n_it = fixed_iterations or max_iter
    it = 0
    if fixed_iterations is not None or np.count_nonzero(rr > tol2 * bn) > budget:
        for it in range(1, n_it + 1):
            matvec(p, q)
            pq = dot(p, q)
            with np.errstate(all="ignore"):
                alpha = np.where(pq > 0, rz / pq, 0.0)
            np.multiply(p, alpha, out=tmp)
            x += tmp
            if it == n_it and fixed_iterations is not None:
                break  # the last fixed step: r, z and p are not used again
            np.multiply(q, alpha, out=tmp)
            r -= tmp
            if fixed_iterations is None:
                rr = dot(r, r)
                if it == n_it or np.count_nonzero(rr > tol2 * bn) <= budget:
                    break  # same stopping rule as testing at the top of the next step
            apply_m(r, z)
            rz_new = dot(r, z)
            with np.errstate(all="ignore"):
                beta = np.where(rz > 0, rz_new / rz, 0.0)
            rz = rz_new
            p *= beta
            p += z
    bad = ~(rr <= tol2 * bn) if fixed_iterations is None else np.zeros(Fb, bool)
    if stats is not None:
        stats.iterations = max(stats.iterations, it)
        stats.dense_frames += int(bad.sum())
    if np.any(bad):
        idx = np.nonzero(bad)[0]
        M = dense_matrix(A6[:, :, idx], Pcm)
        bb = rhs[:, :, idx].reshape(n, len(idx)).T[:, :, None]
        try:
            sol = np.linalg.solve(M, bb)[:, :, 0]
        except np.linalg.LinAlgError:
            sol = np.full((len(idx), n), np.nan)
            for i in range(len(idx)):
                try:
                    sol[i] = np.linalg.solve(M[i], bb[i, :, 0])
                except np.linalg.LinAlgError:
                    pass
        x[:, :, idx] = sol.T.reshape(3, J, len(idx))
    if stats is not None and stats.check:
        res = rhs - matvec(x, q)
        rel = np.sqrt(dot(res, res) / bn)
        stats.max_rel_residual = max(stats.max_rel_residual, float(np.nanmax(rel, initial=0.0)))
    return x


def ht_block(
    m: np.ndarray,
    c: np.ndarray,
    s: np.ndarray,
    model: HolisticModel,
    Zroot: np.ndarray | None,
    x0: np.ndarray | None,
    tol: float = 1e-8,
    stats: SolveStats | None = None,
    fixed_iterations: int | None = None,
    q: np.ndarray | None = None,
    max_iter: int = 40,
) -> np.ndarray:
    """HT of a block of frames in an up-aligned world (up = +z), frames on the last axis.

    ``m (9, J, Fb)`` normal planes of the data term in that world (6 entries of ``A_j``
    then ``g_j``; see :func:`ppp_toolkit.triangulation.dlt.normal_planes`), ``c, s (Fb,)``
    yaw of each frame (``R_f = [[c, s, 0], [-s, c, 0], [0, 0, 1]]``), ``Zroot (3, Fb)``
    the canonical-frame root ``R_f Y_root`` for ``rooting="at"``, ``x0 (3, J, Fb)``
    starting poses (world, finite) or None; ``tol``, ``fixed_iterations``: see
    :func:`solve_system`; ``q (3, J, Fb)``: each frame's prior right-hand side
    (coordinate-major; default the model's ``q`` for every frame, e.g.
    :meth:`HolisticModel.q_for` of a self-calibrated mean).  Returns ``Y (3, J, Fb)``
    (world, up-aligned).
    """
    cm = model._cm()
    mz = rotate_sym_planes(m, c, s)
    rhs = (cm["q"][:, :, None] if q is None else q) - mz[6:9]
    if model.rooting == "at" and Zroot is not None:
        rhs = rhs + np.einsum("kja,af->kjf", cm["Proot"], Zroot)
    z0 = None if x0 is None else yaw_rotate(x0, c, s)
    Z = solve_system(
        mz[:6], rhs, cm["P"], z0, tol=tol, max_iter=max_iter, stats=stats, fixed_iterations=fixed_iterations
    )
    return yaw_rotate(Z, c, s, inverse=True)


# ---------------------------------------------------------------------- reference
def ht_direct(
    A: np.ndarray, B: np.ndarray, Rf: np.ndarray, model: HolisticModel, Yroot: np.ndarray | None = None
) -> np.ndarray:
    """Reference HT of one frame by a direct least-squares solve of the stacked objective.

    ``A (m, 3J)``, ``B (m,)`` the (weighted, normalised) stacked DLT rows of the frame
    (``|A vec(Y) + B|²``), ``Rf (3, 3)`` world -> canonical rotation, ``Yroot (3,)`` world
    root for ``rooting="at"``.  Minimises
    ``|A y + B|² + Σ λ_s |H_s R̃ (y - 1⊗Yroot) - c_s|²`` (``R̃ = kron(I_J, Rf)``; for
    ``"self"`` ``Yroot`` drops out) with ``numpy.linalg.lstsq`` on the stacked rows.
    """
    J = model.skeleton.n_joints
    Rt = np.kron(np.eye(J), Rf)
    rows = [A]
    rhs = [-B]
    shift = np.kron(np.ones(J), Yroot) if (model.rooting == "at" and Yroot is not None) else np.zeros(3 * J)
    for s, lam in zip(model.hops, model.lambdas):
        if lam <= 0:
            continue
        w = np.sqrt(lam)
        rows.append(w * model.H[s] @ Rt)
        rhs.append(w * (model.c[s] + model.H[s] @ Rt @ shift))
    y, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)
    return y.reshape(J, 3)
