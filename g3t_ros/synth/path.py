"""A smooth, hand-held-like, periodic camera path with analytic derivatives.

World frame: z up (like the TUM motion-capture world), room centred on the origin in x, y.
Every channel (x, y, z, yaw, pitch, roll) is a Fourier series with period ``loop_seconds``,
so the camera returns exactly to its start pose after each loop (the revisit), and velocity
and acceleration are exact.  The camera is OpenCV optical: x right, y down, z forward.
"""
from __future__ import annotations

import numpy as np

# Optical camera looking along world +x, level: cam x -> world -y, cam y -> world -z, cam z -> world +x.
R_WORLD_CAM_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

_HARMONICS = 8


def _rot_x(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, i = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([i, o, o], -1), np.stack([o, c, -s], -1), np.stack([o, s, c], -1)], -2)


def _rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, i = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, o], -1), np.stack([s, c, o], -1), np.stack([o, o, i], -1)], -2)


class CameraPath:
    """T_world_cam(t) for t in seconds since the first frame.

    Position p(t) = mean + sum_k a_k cos(k w t) + b_k sin(k w t) (metres), w = 2 pi / period;
    orientation R_world_cam = Rz(yaw) R_WORLD_CAM_LEVEL Rx(pitch) Rz(roll) with the angles
    (radians) as Fourier series too: yaw about world z (the azimuth of the optical axis, from
    world +x towards +y), pitch about the camera x axis (positive = looking up), roll about the
    optical axis.  ``start`` (x, y) or (x, y, yaw_deg) moves the path rigidly so that it starts
    there: p'(t) = Rz(d) (p(t) - p(0)) + (x, y), yaw'(t) = yaw(t) + d with d the yaw change
    (0 without yaw_deg), so speeds and rates are unchanged.
    """

    def __init__(self, rng: np.random.Generator, period_s: float, max_speed: float, max_rate_deg: float,
                 start: tuple | None = None):
        self.period_s = float(period_s)
        self.omega = 2.0 * np.pi / self.period_s
        k = np.arange(1, _HARMONICS + 1, dtype=np.float64)
        self._k = k
        # channels: x, y, z, yaw, pitch, roll; coefficient arrays (6, K)
        mean = np.array([0.0, 0.0, rng.uniform(1.3, 1.5), rng.uniform(0, 2 * np.pi),
                         np.deg2rad(rng.uniform(-16, -8)), 0.0])
        scale = np.array([0.05, 0.05, 0.05, np.deg2rad(8), np.deg2rad(7), np.deg2rad(6)])[:, None] / k[None, :] ** 1.5
        a = rng.normal(size=(6, _HARMONICS)) * scale
        b = rng.normal(size=(6, _HARMONICS)) * scale
        # main loop: an ellipse in x, y and a wide yaw sweep
        rx, ry, phi = rng.uniform(0.5, 0.7), rng.uniform(0.3, 0.45), rng.uniform(0, np.pi)
        a[0, 0], b[0, 0] = rx * np.cos(phi), -ry * np.sin(phi)
        a[1, 0], b[1, 0] = rx * np.sin(phi), ry * np.cos(phi)
        yaw_amp, yaw_phase = np.deg2rad(rng.uniform(40, 55)), rng.uniform(0, 2 * np.pi)
        a[3, 0], b[3, 0] = yaw_amp * np.cos(yaw_phase), yaw_amp * np.sin(yaw_phase)
        for ch in (4, 5):  # roll and pitch excursions of ~5-15 deg
            amp, phase = np.deg2rad(rng.uniform(6, 10)), rng.uniform(0, 2 * np.pi)
            a[ch, 0], b[ch, 0] = amp * np.cos(phase), amp * np.sin(phase)
        self._mean, self._a, self._b = mean, a, b
        self._limit_rates(max_speed, np.deg2rad(max_rate_deg))
        if start is not None:
            self._place(*start)

    def _place(self, x: float, y: float, yaw_deg: float | None = None) -> None:
        """Turn the path about world z and shift it so that it starts at (x, y) [facing yaw_deg]."""
        p0 = self._series(np.zeros(1), 0)[0]
        d = 0.0 if yaw_deg is None else np.deg2rad(yaw_deg) - p0[3]
        Rz = np.array([[np.cos(d), -np.sin(d)], [np.sin(d), np.cos(d)]])
        self._mean[:2] = Rz @ (self._mean[:2] - p0[:2]) + (x, y)
        self._a[:2], self._b[:2] = Rz @ self._a[:2], Rz @ self._b[:2]
        self._mean[3] += d

    def horizontal_extent(self, samples: int = 2000) -> tuple[np.ndarray, np.ndarray]:
        """(2,) lowest and (2,) highest x, y of the camera centre over one period, metres."""
        xy = self.position(np.linspace(0.0, self.period_s, samples, endpoint=False))[:, :2]
        return xy.min(axis=0), xy.max(axis=0)

    def _limit_rates(self, max_speed: float, max_rate: float) -> None:
        """Shrink the periodic parts until speed and angular rate stay below the limits."""
        t = np.linspace(0.0, self.period_s, 2000, endpoint=False)
        for _ in range(20):
            speed = np.linalg.norm(self.velocity(t), axis=-1).max()
            rate = self.angular_rate(t).max()
            if speed <= max_speed and rate <= max_rate:
                return
            if speed > max_speed:
                self._a[:3] *= 0.98 * max_speed / speed
                self._b[:3] *= 0.98 * max_speed / speed
            if rate > max_rate:
                self._a[3:] *= 0.98 * max_rate / rate
                self._b[3:] *= 0.98 * max_rate / rate
        raise RuntimeError("camera path could not be brought under the speed limits")

    def _series(self, t: np.ndarray, derivative: int) -> np.ndarray:
        """(N, 6) channel values (derivative 0), rates (1) or second derivatives (2) at t."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        kw = self._k * self.omega
        phase = t[:, None] * kw[None, :]
        c, s = np.cos(phase), np.sin(phase)
        if derivative == 0:
            return self._mean + c @ self._a.T + s @ self._b.T
        if derivative == 1:
            return (-s * kw) @ self._a.T + (c * kw) @ self._b.T
        return (-c * kw**2) @ self._a.T + (-s * kw**2) @ self._b.T

    def position(self, t) -> np.ndarray:
        """(N, 3) camera centre in the world, metres."""
        return self._series(t, 0)[:, :3]

    def velocity(self, t) -> np.ndarray:
        return self._series(t, 1)[:, :3]

    def acceleration(self, t) -> np.ndarray:
        """(N, 3) second derivative of the camera centre, world frame, m/s^2."""
        return self._series(t, 2)[:, :3]

    def R_world_cam(self, t) -> np.ndarray:
        """(N, 3, 3) camera-to-world rotations."""
        yaw, pitch, roll = self._series(t, 0)[:, 3:].T
        return _rot_z(yaw) @ R_WORLD_CAM_LEVEL @ _rot_x(pitch) @ _rot_z(roll)

    def T_world_cam(self, t) -> np.ndarray:
        """(N, 4, 4) camera-to-world poses."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        T = np.tile(np.eye(4), (t.size, 1, 1))
        T[:, :3, :3] = self.R_world_cam(t)
        T[:, :3, 3] = self.position(t)
        return T

    def angular_rate(self, t, dt: float = 1e-3) -> np.ndarray:
        """(N,) magnitude of the angular velocity, rad/s (central difference)."""
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        R0, R1 = self.R_world_cam(t - dt / 2), self.R_world_cam(t + dt / 2)
        cos = (np.einsum("nij,nij->n", R0, R1) - 1.0) / 2.0
        return np.arccos(np.clip(cos, -1.0, 1.0)) / dt
