"""Rauch–Tung–Striebel smoothing over the EKF's own forward pass.

The filter (:class:`~biomech_ekf.estimation.ekf.MotionEKF`) tells an observer (its ``observer``
attribute, :class:`FilterObserver`) of every transition it makes; :class:`NodeRecorder` turns
them into a chain of :class:`Node` s, one per distinct filter state, each with the transition
that led to it:

* a **plant** step (:class:`PlantTransition`): ``x⁻ = D F x``, ``F = f(dt) ⊗ I``, ``D`` the
  decay of the unobserved coordinates' rates (ekf.py) — the ``F`` the filter used, and the
  prior ``P⁻ = D (F P Fᵀ + Q) D`` exactly as the filter computed it (so the adaptive ``Q`` of
  that step is in it, never recomputed);
* a **chart** step (:class:`ChartTransition`): a re-centring of Euler charts ``x ← g(x)``,
  ``P ← G P Gᵀ`` (root_chart.py), a deterministic transition with Jacobian ``G`` (block-diagonal:
  one 9×9 block per re-centred chart, on its position, velocity and acceleration components) and
  no noise. It happens after a prediction or after an update; either way it gets a node of its
  own, at the same time, whose prior is the re-centred state. Which charts re-centred is read
  from their reference rotations (changed since the previous node).

Updates (markers, IMUs, soft limits) change a node's posterior, not the chain. Every
``initialise`` starts a new *piece*; a reset or re-initialisation ends one: pieces are smoothed
independently.

The backward pass (Rauch, Tung & Striebel 1965; Särkkä, "Bayesian Filtering and Smoothing",
ch. 12), for node k with posterior ``(x_k, P_k)`` and the next node's transition ``A`` and prior
``(x⁻, P⁻)``::

    J_k = P_k Aᵀ (P⁻)⁻¹
    x_k|N = x_k + J_k (x_k+1|N − x⁻)
    P_k|N = P_k + J_k (P_k+1|N − P⁻) J_kᵀ

(:func:`rts_gain`, :func:`rts_step`). ``P⁻`` is factorised after a diagonal scaling (the state
mixes mm-level positions with 10 rad/s² accelerations: its raw condition number reaches 1e10). A
chart step's gain is ``G⁻¹`` on its nine components: smoothing maps the later smoothed state back
into the earlier chart to first order, which is what the filter's linearisation did forwards.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import pairwise
from typing import TYPE_CHECKING, Protocol

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve

from biomech_ekf.estimation.plant import transition_block

if TYPE_CHECKING:
    from biomech_ekf.estimation.ekf import MotionEKF


class FilterObserver(Protocol):
    """What :class:`MotionEKF` calls (``ekf.observer``); every array passed is the filter's own."""

    def on_initialise(self, ekf: MotionEKF) -> None: ...

    def on_reset(self, ekf: MotionEKF) -> None: ...

    def on_restore(self, ekf: MotionEKF) -> None: ...

    def on_predict(
        self, ekf: MotionEKF, time_s: float, dt_s: float, decay: np.ndarray | None, x: np.ndarray, P: np.ndarray
    ) -> None:
        """Called before ``ekf.x, ekf.P`` are replaced: they are the previous posterior; ``x, P``
        the prior ``D F x``, ``D (F P Fᵀ + Q) D`` (before any re-centring)."""

    def on_recentre(self, ekf: MotionEKF, x_before: np.ndarray, P_before: np.ndarray) -> None:
        """Called after the chart re-centred: ``ekf.x, ekf.P`` the new state, the old ones given."""


# ---------------------------------------------------------------------- transitions
@dataclass(frozen=True)
class PlantTransition:
    """``A = D (f(dt) ⊗ I_n)``; ``decay`` the diagonal of D (None: identity)."""

    dt_s: float
    decay: np.ndarray | None = None

    def left(self, M: np.ndarray) -> np.ndarray:
        """A M for M (3n, m), blockwise (never a dense 3n×3n product)."""
        n3 = M.shape[0]
        blocks = M.reshape(3, n3 // 3, -1)
        out = np.tensordot(transition_block(self.dt_s), blocks, axes=(1, 0)).reshape(n3, -1)
        if self.decay is not None:
            out *= self.decay[:, None]
        return out

    def right(self, M: np.ndarray) -> np.ndarray:
        """M A for M (m, 3n), blockwise."""
        m, n3 = M.shape
        scaled = M if self.decay is None else M * self.decay[None, :]
        return np.einsum("mai,ab->mbi", scaled.reshape(m, 3, n3 // 3), transition_block(self.dt_s)).reshape(m, n3)

    def apply(self, x: np.ndarray) -> np.ndarray:
        return self.left(x[:, None])[:, 0]

    @property
    def nbytes(self) -> int:
        return 8 + (0 if self.decay is None else self.decay.nbytes)


@dataclass(frozen=True)
class ChartTransition:
    """Re-centrings, linearised: per re-centred chart, ``G`` (9×9) on its state components."""

    blocks: tuple[tuple[np.ndarray, np.ndarray], ...]  # (state indices, G)

    def left(self, M: np.ndarray) -> np.ndarray:
        out = np.array(M, dtype=float, copy=True)
        for indices, G in self.blocks:
            out[indices] = G @ M[indices]
        return out

    def right(self, M: np.ndarray) -> np.ndarray:
        """M A."""
        out = np.array(M, dtype=float, copy=True)
        for indices, G in self.blocks:
            out[:, indices] = M[:, indices] @ G
        return out

    @property
    def nbytes(self) -> int:
        return sum(i.nbytes + G.nbytes for i, G in self.blocks)


@dataclass(frozen=True)
class MatrixTransition:
    """A dense transition matrix (tests, and any linear model)."""

    A: np.ndarray

    def left(self, M: np.ndarray) -> np.ndarray:
        return self.A @ M

    def right(self, M: np.ndarray) -> np.ndarray:
        return M @ self.A

    @property
    def nbytes(self) -> int:
        return self.A.nbytes


Transition = PlantTransition | ChartTransition | MatrixTransition


@dataclass(eq=False)
class Node:
    """One filter state: the posterior ``(x, P)`` at ``time_s`` after every update there, and how
    the filter got to it from the previous node (``transition`` and its prior; None for the
    first node of a piece). ``reference``: the charts' R_ref of x, (k, 3, 3) in the filter's
    chart order (None: no chart)."""

    time_s: float
    x: np.ndarray
    P: np.ndarray
    transition: Transition | None = None
    x_prior: np.ndarray | None = None
    P_prior: np.ndarray | None = None
    reference: np.ndarray | None = None
    gain: np.ndarray | None = None  # J of this node (to the next one), once computed
    tag: object = None  # what the consumer attaches (e.g. the estimates made at this node)

    @property
    def nbytes(self) -> int:
        arrays = (self.x, self.P, self.x_prior, self.P_prior, self.reference, self.gain)
        size = sum(a.nbytes for a in arrays if a is not None)
        # the prior and posterior share their arrays where no update came in between
        if self.x_prior is self.x and self.P_prior is self.P:
            size -= self.x.nbytes + self.P.nbytes
        return size + (0 if self.transition is None else self.transition.nbytes)


# ---------------------------------------------------------------------- the backward step
def _solve_spd(S: np.ndarray, B: np.ndarray) -> np.ndarray:
    """S⁻¹ B for a symmetric positive definite S, after scaling S to unit diagonal."""
    d = np.sqrt(np.abs(np.diagonal(S)))
    d[d == 0.0] = 1.0
    scale = 1.0 / d
    scaled = S * np.outer(scale, scale)
    try:
        solved = cho_solve(cho_factor(scaled, lower=True, check_finite=False), B * scale[:, None], check_finite=False)
    except LinAlgError:  # not numerically positive definite: least squares
        solved = np.linalg.lstsq(scaled, B * scale[:, None], rcond=None)[0]
    return solved * scale[:, None]


def rts_gain(node: Node, following: Node) -> np.ndarray:
    """``J = P Aᵀ (P⁻)⁻¹`` of ``node`` with the transition and prior of ``following``."""
    assert following.transition is not None and following.P_prior is not None
    AP = following.transition.left(node.P)  # A P = (P Aᵀ)ᵀ
    return _solve_spd(following.P_prior, AP).T  # (P⁻⁻¹ A P)ᵀ = P Aᵀ P⁻⁻¹


def rts_step(
    node: Node,
    following: Node,
    x_smoothed: np.ndarray,
    P_smoothed: np.ndarray | None,
    cache_gain: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The smoothed ``(x, P)`` of ``node`` from the smoothed state of ``following`` (P: None
    for the mean alone). ``cache_gain`` keeps J on the node (the fixed-lag smoother reuses it)."""
    J = node.gain
    if J is None:
        J = rts_gain(node, following)
        if cache_gain:
            node.gain = J
    assert following.x_prior is not None and following.P_prior is not None
    x = node.x + J @ (x_smoothed - following.x_prior)
    if P_smoothed is None:
        return x, None
    P = node.P + J @ (P_smoothed - following.P_prior) @ J.T
    return x, 0.5 * (P + P.T)


def smooth_piece(
    nodes: list[Node],
    x_end: np.ndarray | None = None,
    P_end: np.ndarray | None = None,
    with_covariance: bool = True,
):
    """Yield ``(index, x_k|N, P_k|N)`` from the last node of ``nodes`` back to the first.

    The last node's smoothed state is ``(x_end, P_end)`` when given (the smoothed state from
    beyond the window), else its own posterior.
    """
    if not nodes:
        return
    last = nodes[-1]
    x = last.x if x_end is None else x_end
    P = (last.P if P_end is None else P_end) if with_covariance else None
    yield len(nodes) - 1, x, P
    for k in range(len(nodes) - 2, -1, -1):
        x, P = rts_step(nodes[k], nodes[k + 1], x, P)
        yield k, x, P


# ---------------------------------------------------------------------- recording the filter
def filter_charts(ekf) -> list:
    """The filter's Euler charts, in order (``ekf.charts``, or the single ``ekf.chart``)."""
    charts = getattr(ekf, "charts", None)
    if charts is not None:
        return list(charts)
    chart = getattr(ekf, "chart", None)
    return [] if chart is None else [chart]


def chart_references(ekf) -> np.ndarray | None:
    """Every chart's R_ref, (k, 3, 3); None without charts."""
    charts = filter_charts(ekf)
    return np.array([c.reference for c in charts]) if charts else None


def set_chart_references(ekf, references: np.ndarray | None) -> None:
    for k, chart in enumerate(filter_charts(ekf)):
        chart.set_reference(np.eye(3) if references is None else references[k])


class NodeRecorder:
    """A :class:`FilterObserver` that records the filter's pass as pieces of :class:`Node` s.

    ``nodes`` is the current piece; a finished piece is handed to ``on_piece(nodes)`` (default:
    kept in ``pieces``). Arrays are copied when recorded (the filter may replace or reuse them).
    :meth:`sync` brings the last node's posterior up to date (after updates).
    """

    def __init__(self, on_piece=None) -> None:
        self.nodes: list[Node] = []
        self.pieces: list[list[Node]] = []
        self._on_piece = on_piece
        self._source: tuple[np.ndarray, np.ndarray] | None = None  # the filter's arrays of the last posterior
        self.recentrings = 0

    # -- helpers
    @staticmethod
    def _reference(ekf: MotionEKF) -> np.ndarray | None:
        return chart_references(ekf)

    def _set_posterior(self, x: np.ndarray, P: np.ndarray) -> None:
        """The last node's posterior = (x, P) (copied unless these are the arrays recorded last)."""
        if not self.nodes:
            return
        if self._source is not None and self._source[0] is x and self._source[1] is P:
            return
        node = self.nodes[-1]
        node.x, node.P = x.copy(), P.copy()
        self._source = (x, P)

    def sync(self, ekf: MotionEKF) -> Node | None:
        """The last node, its posterior the filter's current state (None: no piece open)."""
        if not self.nodes or ekf.time_s is None:
            return None
        self._set_posterior(ekf.x, ekf.P)
        return self.nodes[-1]

    def start(self, ekf: MotionEKF) -> None:
        """Open a piece at the filter's current state (it must be initialised)."""
        self.close()
        x, P = ekf.x.copy(), ekf.P.copy()
        self.nodes = [Node(float(ekf.time_s), x, P, reference=self._reference(ekf))]  # type: ignore[arg-type]
        self._source = (ekf.x, ekf.P)

    def close(self) -> None:
        """End the current piece (handed on)."""
        if self.nodes:
            piece, self.nodes = self.nodes, []
            if self._on_piece is not None:
                self._on_piece(piece)
            else:
                self.pieces.append(piece)
        self._source = None

    def _append(self, node: Node, x_source: np.ndarray, P_source: np.ndarray) -> None:
        self.nodes.append(node)
        self._source = (x_source, P_source)

    # -- FilterObserver
    def on_initialise(self, ekf: MotionEKF) -> None:
        self.start(ekf)

    def on_reset(self, ekf: MotionEKF) -> None:
        self.close()

    def on_restore(self, ekf: MotionEKF) -> None:
        """Back to an earlier state (late data re-filtered, or a new calibration): the chain is cut
        after the last node at that time in the same chart, which takes the restored state."""
        if ekf.time_s is None:
            self.close()
            return
        reference = self._reference(ekf)
        for k in range(len(self.nodes) - 1, -1, -1):
            node = self.nodes[k]
            if node.time_s < ekf.time_s:
                break
            same_chart = (
                node.reference is None
                if reference is None
                else node.reference is not None and np.array_equal(node.reference, reference)
            )
            if node.time_s == ekf.time_s and same_chart:
                del self.nodes[k + 1 :]
                node.gain = None
                self._source = None
                self._set_posterior(ekf.x, ekf.P)
                return
        self.start(ekf)  # no such node: a piece of its own from the restored state

    def on_predict(
        self, ekf: MotionEKF, time_s: float, dt_s: float, decay: np.ndarray | None, x: np.ndarray, P: np.ndarray
    ) -> None:
        if not self.nodes:
            self.start(ekf)
        self._set_posterior(ekf.x, ekf.P)
        prior_x, prior_P = x.copy(), P.copy()
        transition = PlantTransition(dt_s, None if decay is None else decay.copy())
        node = Node(time_s, prior_x, prior_P, transition, prior_x, prior_P, self.nodes[-1].reference)
        self._append(node, x, P)

    def on_recentre(self, ekf: MotionEKF, x_before: np.ndarray, P_before: np.ndarray) -> None:
        if not self.nodes:
            return
        self._set_posterior(x_before, P_before)
        before = self.nodes[-1].reference
        references = self._reference(ekf)
        blocks = []
        for k, chart in enumerate(filter_charts(ekf)):
            if before is None or not np.array_equal(before[k], chart.reference):
                _, G = chart.transform(x_before)  # the Jacobian the re-centring applied (a function of x)
                blocks.append((chart.state_indices.copy(), G))
        if not blocks:
            return
        prior_x, prior_P = ekf.x.copy(), ekf.P.copy()
        node = Node(
            self.nodes[-1].time_s, prior_x, prior_P, ChartTransition(tuple(blocks)), prior_x, prior_P, references
        )
        self._append(node, ekf.x, ekf.P)
        self.recentrings += 1


# ---------------------------------------------------------------------- the observed jerk's share of P
# The smoothed covariance is the sum of the smoothed error's responses to independent sources: the
# initial error, the measurement noise, and the plant's jerk. The jerk's response can be followed
# on its own through the recorded chain: forwards, the filter error of jerk alone is
# ``e⁻ = A e − w``, ``e⁺ = L e⁻`` with ``L = I − K H = P⁺ (P⁻)⁻¹`` (exact for the Kalman update and
# the linearised EKF update alike), so its covariance is ``D⁻ = A D⁺ Aᵀ + Q``, ``D⁺ = L D⁻ Lᵀ``;
# backwards, ``e^s_k = (I − J A) e_k + J e^s_{k+1} + J w_k``, and writing ``e^s_{k+1} = M_{k+1}
# e_{k+1} + u_{k+1}`` (``u`` independent of the filter error at k+1)::
#
#     M_k   = I − J A + J M_{k+1} L_{k+1} A
#     D^s_k = M_k D⁺_k M_kᵀ + Ψ Q Ψᵀ + J (D^s_{k+1} − M_{k+1} D⁺_{k+1} M_{k+1}ᵀ) Jᵀ,  Ψ = J (I − M_{k+1} L_{k+1})
#
# (the smoother is linear in its sources, so each source's response has a covariance of its own;
# checked against Monte Carlo in test/test_smoother.py). Only
# the jerk of the coordinates the step observed (``Q`` restricted to them) is followed: the jerk of
# a coordinate in a gap is the motion the markers missed, and stays in.


def update_map(node: Node) -> np.ndarray | None:
    """``L = P⁺ (P⁻)⁻¹`` of the updates at ``node`` (None: no update, L = I)."""
    if node.P_prior is None or node.P is node.P_prior or np.array_equal(node.P, node.P_prior):
        return None
    return _solve_spd(node.P_prior, node.P).T  # (P⁻⁻¹ P⁺)ᵀ = P⁺ P⁻⁻¹, both symmetric


def observed_jerk(node: Node, following: Node) -> np.ndarray | None:
    """The process noise ``Q = P⁻ − A P Aᵀ`` of the step to ``following``, restricted to the
    coordinates the step observed (the unobserved ones are those its decay moves) and to each
    coordinate's own 3×3 block (the plant's Q is per coordinate); None for a chart step (no noise)."""
    transition = following.transition
    if not isinstance(transition, PlantTransition) or following.P_prior is None:
        return None
    n = node.x.size // 3
    diff = following.P_prior - transition.left(transition.left(node.P).T).T
    observed = np.ones(n, dtype=bool) if transition.decay is None else transition.decay[n : 2 * n] >= 1.0
    rows = np.flatnonzero(observed)
    Q = np.zeros_like(diff)
    for a in range(3):
        for b in range(3):
            Q[a * n + rows, b * n + rows] = diff[a * n + rows, b * n + rows]
    return Q


def forward_jerk_response(nodes: list[Node], start: np.ndarray) -> list[np.ndarray]:
    """``D⁺`` at every node of ``nodes`` (the filter error's covariance from the observed jerk
    alone) from ``start`` at the first node (zero at an initialisation)."""
    out = [start]
    for node, following in pairwise(nodes):
        assert following.transition is not None
        D = following.transition.left(following.transition.left(out[-1]).T).T
        Q = observed_jerk(node, following)
        if Q is not None:
            D = D + Q
        L = update_map(following)
        out.append(D if L is None else L @ D @ L.T)
    return out


@dataclass
class JerkResponse:
    """The smoothed response at one node: ``e^s = M e⁺ + u``; ``smoothed`` = D^s, ``filtered`` = M D⁺ Mᵀ."""

    M: np.ndarray
    smoothed: np.ndarray
    filtered: np.ndarray

    @classmethod
    def at_end(cls, D: np.ndarray) -> JerkResponse:
        """The last node smoothed from its own posterior: D^s = D⁺."""
        return cls(np.eye(D.shape[0]), D, D)


def smooth_jerk_response(
    node: Node, following: Node, gain: np.ndarray, D: np.ndarray, later: JerkResponse
) -> JerkResponse:
    """The recursion above, one step back: ``node``'s response from ``following``'s (``later``);
    ``gain`` the RTS gain J of ``node``, ``D`` its ``D⁺``."""
    transition = following.transition
    assert transition is not None
    L = update_map(following)
    ML = later.M if L is None else later.M @ L
    M = np.eye(D.shape[0]) - transition.right(gain) + gain @ transition.right(ML)
    filtered = M @ D @ M.T
    smoothed = filtered + gain @ (later.smoothed - later.filtered) @ gain.T
    Q = observed_jerk(node, following)
    if Q is not None:
        psi = gain - gain @ ML
        smoothed = smoothed + psi @ Q @ psi.T
    return JerkResponse(M, 0.5 * (smoothed + smoothed.T), filtered)


def smooth_piece_with_jerk_response(
    nodes: list[Node],
    responses: list[np.ndarray],
    later: JerkResponse,
    x_end: np.ndarray | None = None,
    P_end: np.ndarray | None = None,
):
    """:func:`smooth_piece` (the same states, bit for bit) yielding ``(index, x_k|N, P_k|N,
    JerkResponse)``; ``responses`` the nodes' ``D⁺`` (:func:`forward_jerk_response`), ``later`` the
    last node's smoothed response (:meth:`JerkResponse.at_end`, or the one from beyond the window)."""
    if not nodes:
        return
    x = nodes[-1].x if x_end is None else x_end
    P: np.ndarray | None = nodes[-1].P if P_end is None else P_end
    response = later
    yield len(nodes) - 1, x, P, response
    for k in range(len(nodes) - 2, -1, -1):
        x, P = rts_step(nodes[k], nodes[k + 1], x, P, cache_gain=True)
        gain = nodes[k].gain
        assert P is not None and gain is not None  # rts_step carries P and cached the gain
        response = smooth_jerk_response(nodes[k], nodes[k + 1], gain, responses[k], response)
        nodes[k].gain = None
        yield k, x, P, response
