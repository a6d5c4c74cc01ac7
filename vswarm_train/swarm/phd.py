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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..settings import check_settings, setting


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


@dataclass
class GmPhdFilter:
    """The filter's Gaussian mixture: weights (J,), means (J, 4), covariances (J, 4, 4)."""

    cfg: TrackerConfig = field(default_factory=TrackerConfig)
    w: np.ndarray = field(default_factory=lambda: np.zeros(0))
    m: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    P: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))

    @property
    def R(self) -> np.ndarray:
        return np.diag([self.cfg.std_range, math.radians(self.cfg.std_bearing_deg)]) ** 2

    def step(self, z: np.ndarray, own_velocity: np.ndarray, dt: float) -> np.ndarray:
        """One scan: ``z`` (M, 2) measurements [range m, bearing rad], the drone's velocity
        over the step (2,), ``dt`` s; returns the tracks' states (K, 4)."""
        z = np.asarray(z, float).reshape(-1, 2)
        self.predict(own_velocity, dt)
        self.birth(z)
        self.update(z)
        self.prune()
        return self.m[self.w >= self.cfg.weight_thresh]

    def predict(self, own_velocity: np.ndarray, dt: float) -> None:
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        self.m = self.m @ F.T
        self.m[:, :2] -= np.asarray(own_velocity, float)[:2] * dt  # the drone moved
        self.P = F @ self.P @ F.T + process_noise(dt, self.cfg.std_process)
        self.w = self.w * self.cfg.survival_prob

    def birth(self, z: np.ndarray) -> None:
        """A component at each measurement's position, at rest, of weight ``birth_weight``."""
        if not len(z):
            return
        c = self.cfg
        m = np.zeros((len(z), 4))
        m[:, :2] = from_polar(z)
        P = np.diag([c.birth_std_pos**2] * 2 + [c.birth_std_vel**2] * 2)
        self.w = np.concatenate([self.w, np.full(len(z), c.birth_weight)])
        self.m = np.concatenate([self.m, m])
        self.P = np.concatenate([self.P, np.repeat(P[None], len(z), 0)])

    def update(self, z: np.ndarray) -> None:
        c = self.cfg
        missed = (1 - c.detection_prob) * self.w
        if not len(z) or not len(self.w):
            self.w = missed
            return
        px, py = self.m[:, 0], self.m[:, 1]
        r2 = np.maximum(px**2 + py**2, 1e-12)
        r = np.sqrt(r2)
        H = np.zeros((len(self.w), 2, 4))
        H[:, 0, 0], H[:, 0, 1] = px / r, py / r
        H[:, 1, 0], H[:, 1, 1] = -py / r2, px / r2
        S = H @ self.P @ H.transpose(0, 2, 1) + self.R
        S_inv = np.linalg.inv(S)
        K = self.P @ H.transpose(0, 2, 1) @ S_inv  # (J, 4, 2)
        P_upd = (np.eye(4) - K @ H) @ self.P
        eta = to_polar(self.m[:, :2])  # (J, 2)
        nu = z[None, :, :] - eta[:, None, :]  # (J, M, 2)
        nu[..., 1] = (nu[..., 1] + np.pi) % (2 * np.pi) - np.pi  # bearing residual wrapped
        maha = np.einsum("jmi,jik,jmk->jm", nu, S_inv, nu)
        q = np.exp(-0.5 * maha) / (2 * np.pi * np.sqrt(np.linalg.det(S)))[:, None]
        wz = c.detection_prob * self.w[:, None] * q  # (J, M)
        wz = wz / (c.clutter_per_m2 + wz.sum(0, keepdims=True))
        mz = self.m[:, None, :] + np.einsum("jik,jmk->jmi", K, nu)  # (J, M, 4)
        self.w = np.concatenate([missed, wz.T.reshape(-1)])
        self.m = np.concatenate([self.m, mz.transpose(1, 0, 2).reshape(-1, 4)])
        self.P = np.concatenate([self.P, np.tile(P_upd, (len(z), 1, 1))])

    def prune(self) -> None:
        """Truncate below ``trunc_thresh``, merge within ``merge_thresh`` of the heaviest left
        (its covariance's Mahalanobis distance), keep the ``max_components`` heaviest."""
        c = self.cfg
        keep = self.w > c.trunc_thresh
        w, m, P = self.w[keep], self.m[keep], self.P[keep]
        if not len(w):
            self.w, self.m, self.P = w, m, P
            return
        # gap[j, i]: component i's squared distance from j in j's covariance, all pairs at once
        d = m[None, :, :] - m[:, None, :]
        gap = np.einsum("jik,jkl,jil->ji", d, np.linalg.inv(P), d)
        group = np.full(len(w), -1)
        for j in np.argsort(-w, kind="stable"):  # the heaviest left first
            if group[j] < 0:
                group[(group < 0) & (gap[j] <= c.merge_thresh)] = j
        heads, group = np.unique(group, return_inverse=True)
        total = np.bincount(group, w, len(heads))
        m = np.zeros((len(heads), 4))
        np.add.at(m, group, w[:, None] * self.m[keep])
        m /= np.maximum(total, 1e-300)[:, None]
        P_sum = np.zeros((len(heads), 4, 4))
        np.add.at(P_sum, group, w[:, None, None] * P)
        w, P = total, P_sum / np.maximum(total, 1e-300)[:, None, None]
        if len(w) > c.max_components:
            order = np.argsort(-w)[: c.max_components]
            w_kept = w[order] * (w.sum() / w[order].sum())
            w, m, P = w_kept, m[order], P[order]
        self.w, self.m, self.P = w, m, P
