"""The flight stack's tracker: an extended GM-PHD filter in 2-D with polar measurements
(lis-epfl/vswarm ``extended_gmphd_filter_2d_polar.py``, ``multi_target_tracking_node.py``;
reference §9), usable outside the simulator.

State ``[px, py, vx, vy]`` of a neighbour relative to the drone, in the world's axes (the drone
holds its yaw at 0); constant-velocity motion with the piecewise white-noise acceleration ``Q``;
the drone's own velocity is the control input (egomotion); measurement ``[range, bearing]``,
linearised per component (EKF). Each step: a birth component at every measurement, predict,
update (missed-detection term and one term per measurement), then truncate, merge and cap;
tracks are the components of weight >= ``weight_thresh``.

Two differences from the flight stack's code, both where its code is not what it meant: the
bearing residual is wrapped to [-pi, pi] (the code subtracts raw angles, so a neighbour behind
the drone, where atan2 jumps from pi to -pi, gets a residual of 2 pi and is lost), and the
egomotion moves the neighbour by minus the drone's own displacement (the code adds ``u dt`` to
the state; its velocity topic is in the body frame, a sign its tests never met).

Written here rather than taken from Stone Soup (whose GM-PHD updater is MIT and on PyPI): the
point is the flight stack's filter exactly (its births at every measurement, its merge of
means and covariances without the spread term, its cap's reweighting, its extraction by
weight), which Stone Soup composes differently, and one numpy module steps all the drones'
filters at once, which a per-filter object does not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..settings import check_settings, setting
from .sensor import wrap


@dataclass(frozen=True)
class TrackerConfig:
    """The GM-PHD filter's settings; the defaults are the flight stack's code (reference §9)."""

    std_range: float = setting(0.2, "m, measurement noise in range (R, constant)")
    std_bearing_deg: float = setting(3.0, "degrees, measurement noise in bearing (R, constant)")
    std_process: float = setting(1.0, "m/s^2, white acceleration noise of a neighbour (Q)")
    detection_prob: float = setting(1.0, "p_d: a neighbour in view is detected")
    survival_prob: float = setting(0.99, "p_s: a track survives a step")
    clutter_per_m2: float = setting(0.0, "clutter intensity: false measurements per m^2")
    birth_weight: float = setting(1e-6, "weight of the component born at each measurement")
    birth_std_pos: float = setting(1.0, "m, a born component's position spread")
    birth_std_vel: float = setting(1.0, "m/s, a born component's velocity spread")
    trunc_thresh: float = setting(1e-5, "components lighter than this are dropped")
    merge_thresh: float = setting(2.0, "squared Mahalanobis distance within which components merge")
    max_components: int = setting(50, "components kept, the heaviest")
    weight_thresh: float = setting(0.5, "a component this heavy is a track")

    def __post_init__(self) -> None:
        check_settings(
            "tracker settings",
            self,
            positive=("std_range", "std_bearing_deg", "std_process", "birth_std_pos"),
            probability=("detection_prob", "survival_prob"),
            non_negative=("clutter_per_m2", "birth_weight", "trunc_thresh", "merge_thresh"),
            at_least_one=("max_components",),
        )


# The flight stack's code and the paper's text (reference §9): the paper gives p_d 0.9, p_s 1.0
# and a clutter intensity of 1 / 10^2; the code runs p_d 1.0, p_s 0.99 and no clutter.
TRACKERS = {
    "flightstack": TrackerConfig(),
    "paper": TrackerConfig(detection_prob=0.9, survival_prob=1.0, clutter_per_m2=1 / 10**2),
}


def process_noise(dt: float, std: float) -> np.ndarray:
    """Piecewise white-noise acceleration: [[dt^4/4 I, dt^3/2 I], [dt^3/2 I, dt^2 I]] std^2."""
    i2 = np.eye(2)
    q = np.block([[dt**4 / 4 * i2, dt**3 / 2 * i2], [dt**3 / 2 * i2, dt**2 * i2]])
    return q * std**2


def to_polar(xy: np.ndarray) -> np.ndarray:
    """(..., 2) cartesian -> (..., 2) [range, bearing atan2(y, x)]."""
    return np.stack([np.hypot(xy[..., 0], xy[..., 1]), np.arctan2(xy[..., 1], xy[..., 0])], -1)


def from_polar(z: np.ndarray) -> np.ndarray:
    return np.stack([z[..., 0] * np.cos(z[..., 1]), z[..., 0] * np.sin(z[..., 1])], -1)


class GmPhdFilters:
    """The GM-PHD filters of ``n`` drones, stepped together: each drone's mixture is a row of
    padded arrays, weights (n, J), means (n, J, 4), covariances (n, J, 4, 4), a weight of 0
    marking padding. Every drone's filter is the same arithmetic as one filter alone."""

    def __init__(self, cfg: TrackerConfig, n: int = 1):
        self.cfg = cfg
        self.w = np.zeros((n, 0))
        self.m = np.zeros((n, 0, 4))
        self.P = np.zeros((n, 0, 4, 4))

    @property
    def R(self) -> np.ndarray:
        return np.diag([self.cfg.std_range, math.radians(self.cfg.std_bearing_deg)]) ** 2

    def step(self, scans: list[np.ndarray], own_velocity: np.ndarray, dt: float):
        """One scan of every drone: ``scans[i]`` (M_i, 2) measurements [range m, bearing rad],
        ``own_velocity`` (n, 2) each drone's velocity, ``dt`` s; returns each drone's tracks'
        states, a list of (K_i, 4)."""
        self.advance(scans, own_velocity, dt)
        means, strong = self.tracks()
        return [means[i, strong[i]] for i in range(len(scans))]

    def advance(self, scans: list[np.ndarray], own_velocity: np.ndarray, dt: float) -> None:
        """``step`` without forming each drone's list of tracks (``tracks`` gives them
        padded, as the simulation reads them)."""
        n, most = len(scans), max((len(z) for z in scans), default=0)
        z = np.zeros((n, most, 2))
        valid = np.zeros((n, most), bool)
        for i, zi in enumerate(scans):
            z[i, : len(zi)] = np.asarray(zi, float).reshape(-1, 2)
            valid[i, : len(zi)] = True
        self.predict(np.asarray(own_velocity, float).reshape(n, 2), dt)
        self.birth(z, valid)
        self.update(z, valid)
        self.prune()

    def tracks(self) -> tuple[np.ndarray, np.ndarray]:
        """Every drone's components' states (n, J, 4) and which of them are tracks (n, J):
        weight >= ``weight_thresh``."""
        return self.m, self.w >= self.cfg.weight_thresh

    def predict(self, own_velocity: np.ndarray, dt: float) -> None:
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        self.m = self.m @ F.T
        self.m[..., :2] -= own_velocity[:, None, :] * dt  # the drone moved
        self.P = F @ self.P @ F.T + process_noise(dt, self.cfg.std_process)
        self.w = self.w * self.cfg.survival_prob

    def birth(self, z: np.ndarray, valid: np.ndarray) -> None:
        """A component at each measurement's position, at rest, of weight ``birth_weight``."""
        c = self.cfg
        m = np.zeros((*z.shape[:2], 4))
        m[..., :2] = from_polar(z)
        P = np.diag([c.birth_std_pos**2] * 2 + [c.birth_std_vel**2] * 2)
        self.w = np.concatenate([self.w, np.where(valid, c.birth_weight, 0.0)], 1)
        self.m = np.concatenate([self.m, m], 1)
        self.P = np.concatenate([self.P, np.broadcast_to(P, (*z.shape[:2], 4, 4))], 1)

    def update(self, z: np.ndarray, valid: np.ndarray) -> None:
        c = self.cfg
        missed = (1 - c.detection_prob) * self.w
        n, J = self.w.shape
        M = z.shape[1]
        if not M or not J:
            self.w = missed
            return
        px, py = self.m[..., 0], self.m[..., 1]
        r2 = np.maximum(px**2 + py**2, 1e-12)
        r = np.sqrt(r2)
        # The Jacobian of [range, bearing]: its velocity columns are 0, so H here is its
        # position block (n, J, 2, 2) and the products take P's position columns.
        H = np.stack([px / r, py / r, -py / r2, px / r2], -1).reshape(n, J, 2, 2)
        PHt = self.P[..., :2] @ np.swapaxes(H, -1, -2)  # (n, J, 4, 2)
        S = H @ PHt[..., :2, :] + self.R
        det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
        S_inv = np.stack([S[..., 1, 1], -S[..., 0, 1], -S[..., 1, 0], S[..., 0, 0]], -1)
        S_inv = S_inv.reshape(n, J, 2, 2) / det[..., None, None]  # 2 x 2: the adjugate
        K = PHt @ S_inv  # (n, J, 4, 2)
        P_upd = self.P - K @ (H @ self.P[..., :2, :])  # (I - K H) P
        eta = to_polar(self.m[..., :2])  # (n, J, 2)
        nu = z[:, None, :, :] - eta[:, :, None, :]  # (n, J, M, 2)
        nu[..., 1] = wrap(nu[..., 1])  # the bearing residual, in [-pi, pi)
        maha = np.einsum("njmi,njik,njmk->njm", nu, S_inv, nu)
        q = np.exp(-0.5 * maha) / (2 * np.pi * np.sqrt(det))[..., None]
        wz = c.detection_prob * self.w[..., None] * q * valid[:, None, :]  # (n, J, M)
        total = c.clutter_per_m2 + wz.sum(1, keepdims=True)
        wz = np.divide(wz, total, out=np.zeros_like(wz), where=total > 0)
        # The mixture is [the J missed terms, then per measurement its J terms]; truncated
        # here (as prune would, heaviest first), so that only the kept terms' means are formed:
        # of the J x (M + 1) terms most weigh nothing (a component far from a measurement).
        w = np.concatenate([missed, wz.transpose(0, 2, 1).reshape(n, -1)], 1)
        order, w = heaviest(w, w > c.trunc_thresh)
        detected = order >= J
        j = np.where(detected, (order - J) % J, order)  # the component each term comes from
        zi = np.where(detected, (order - J) // J, 0)  # and its measurement
        rows = np.arange(n)[:, None]
        gain = np.einsum("nqik,nqk->nqi", K[rows, j], nu[rows, j, zi])
        m = self.m[rows, j] + np.where(detected[..., None], gain, 0.0)
        P = np.where(detected[..., None, None], P_upd[rows, j], self.P[rows, j])
        self._assign(w, m, P)

    def _compact(self, keep: np.ndarray) -> None:
        """Each drone's components where ``keep``, heaviest first, the padding cut."""
        order, w = heaviest(self.w, keep)
        m = np.take_along_axis(self.m, order[..., None], 1)
        self._assign(w, m, np.take_along_axis(self.P, order[..., None, None], 1))

    def _assign(self, w: np.ndarray, m: np.ndarray, P: np.ndarray) -> None:
        """The mixture ``w, m, P``; padding (weight 0) at rest at the origin with a unit
        covariance (inverted in prune)."""
        pad = w <= 0
        self.w = w
        self.m = np.where(pad[..., None], 0.0, m)
        self.P = np.where(pad[..., None, None], np.eye(4), P)

    def prune(self) -> None:
        """Truncate below ``trunc_thresh``; merge, the heaviest left first, every component
        within ``merge_thresh`` of it in its covariance's Mahalanobis distance (weights
        summed, means and covariances weight-averaged); keep the ``max_components`` heaviest,
        their weights scaled to the sum of all."""
        c = self.cfg
        self._compact(self.w > c.trunc_thresh)
        J = self.w.shape[1]
        if not J:
            return
        group = merge_groups(mahalanobis(self.m, self.P) <= c.merge_thresh, self.w > 0)
        heads = (group[:, None, :] == np.arange(J)[None, :, None]).astype(float)  # (n, head, j)
        weighted = heads * self.w[:, None, :]
        w = weighted.sum(2)
        safe = np.where(w > 0, w, 1.0)
        self.m = (weighted @ self.m) / safe[..., None]
        self.P = (weighted @ self.P.reshape(len(w), J, 16)).reshape(-1, J, 4, 4)
        self.P /= safe[..., None, None]
        self.w = w
        total = self.w.sum(1, keepdims=True)
        self._compact(self.w > 0)
        if self.w.shape[1] > c.max_components:
            kept = self.w[:, : c.max_components]
            self.w = kept * (total / np.maximum(kept.sum(1, keepdims=True), 1e-300))
            self.m = self.m[:, : c.max_components]
            self.P = self.P[:, : c.max_components]


def mahalanobis(m: np.ndarray, P: np.ndarray) -> np.ndarray:
    """(n, j, i) the squared Mahalanobis distance of mean i from mean j in j's covariance,
    (m_i - m_j)' P_j^-1 (m_i - m_j), of each drone's components ``m`` (n, J, 4), ``P``.

    Expanded as m_i' A m_i - 2 m_j' A m_i + m_j' A m_j (A = P_j^-1), three batched matrix
    products instead of J x J small ones: six times faster for 10 drones' mixtures; it
    differs from the difference form by rounding (1e-12 in a gate of 2)."""
    n, J = m.shape[:2]
    A = np.linalg.inv(P)
    outer = (m[..., :, None] * m[..., None, :]).reshape(n, J, 16)
    a_m = (A @ m[..., None])[..., 0]  # (n, j, 4)
    mt = np.swapaxes(m, 1, 2)
    own = (a_m * m).sum(-1)[..., None]
    return A.reshape(n, J, 16) @ np.swapaxes(outer, 1, 2) - 2 * (a_m @ mt) + own


def merge_groups(reach: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The greedy merge's groups: per drone, components sorted heaviest first, the first
    ungrouped one heads a group that takes every ungrouped component it reaches
    (``reach[n, j, i]``: j's Mahalanobis gate holds i), then the next ungrouped one, and so on.
    Returns each component's head (n, J), ``J`` for padding (``valid`` False).

    The same groups as that loop, found in rounds rather than one component at a time: j
    heads a group exactly when no earlier head reaches it, so a round makes heads of those
    whose every earlier reacher is known to be absorbed, then absorbs those an earlier head
    reaches. The first undecided component is decided in each round, and a chain of
    dependencies is short, so a few rounds do what J steps did. A component joins the first
    head that reaches it, the one the loop would have given it to."""
    n, J = valid.shape
    edge = reach & np.triu(np.ones((J, J), bool), 1) & valid[:, :, None] & valid[:, None, :]
    head = np.zeros((n, J), bool)
    undecided = valid.copy()
    while undecided.any():
        blocked = (edge & (undecided | head)[:, :, None]).any(1)
        head |= undecided & ~blocked
        undecided &= ~head
        undecided &= ~(edge & head[:, :, None]).any(1)
    joins = (edge | np.eye(J, dtype=bool)) & head[:, :, None]  # (n, head, component)
    return np.where(valid, joins.argmax(1), J)


def heaviest(w: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ``w`` (n, J), the indices of the entries where ``keep``, heaviest first
    (ties in index order), padded to the longest row, and their weights (0 for padding)."""
    w = np.where(keep, w, 0.0)
    order = np.argsort(-w, axis=1, kind="stable")[:, : int(keep.sum(1).max(initial=0))]
    return order, np.take_along_axis(w, order, 1)


class GmPhdFilter(GmPhdFilters):
    """One drone's filter: ``step(z, own_velocity, dt)`` with ``z`` (M, 2), returns (K, 4)."""

    def __init__(self, cfg: TrackerConfig | None = None):
        super().__init__(cfg or TrackerConfig(), 1)

    def step(self, z: np.ndarray, own_velocity: np.ndarray, dt: float) -> np.ndarray:
        return super().step([np.asarray(z, float).reshape(-1, 2)], own_velocity, dt)[0]
