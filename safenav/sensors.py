r"""Simulated range finder (2-D lidar) for circular obstacles inside a walled rectangle.

A pose :math:`(x, y, \theta)` casts ``n_beams`` rays from :math:`o = (x, y)` at world angles
:math:`\theta + \phi_k`, unit directions :math:`u_k = (\cos(\theta+\phi_k), \sin(\theta+\phi_k))`.
The reading of beam :math:`k` is

.. math::

    z_k = \mathrm{clip}\Big(\min\big(t_{\text{wall}}(u_k),\ \min_i t_i(u_k)\big)
          + \varepsilon_k,\ 0,\ r_{\max}\Big), \qquad
    \varepsilon_k \sim \mathcal N(0, \sigma^2),

where :math:`\sigma` is ``noise_std`` (:math:`\varepsilon = 0` when :math:`\sigma = 0`).

*Circle* :math:`i` (centre :math:`c_i`, radius :math:`r_i`): with :math:`w = c_i - o`,
points on the ray satisfy :math:`\lVert o + t u - c_i \rVert^2 = r_i^2`, i.e.
:math:`t^2 - 2 b t + q = 0` with :math:`b = u \cdot w` and :math:`q = \lVert w \rVert^2 - r_i^2`.
The roots are :math:`t_\mp = b \mp \sqrt{b^2 - q}`. Outside the circle (:math:`q > 0`)
both roots have the sign of :math:`b`, so the nearest non-negative root is
:math:`t_i = t_-` when :math:`b \ge 0` and :math:`b^2 \ge q` (tangent rays count as hits), and
:math:`t_i = \infty` otherwise. A pose inside or on any circle (:math:`q \le 0`, where
:math:`t = 0` or a root of each sign exists) reads 0 on every beam.

*Walls* :math:`[x_{\min}, x_{\max}] \times [y_{\min}, y_{\max}]`, pose assumed inside:
:math:`t_{\text{wall}} = \min(t_x, t_y)` with :math:`t_x = (x_{\max} - x)/u_x` if
:math:`u_x > 0`, :math:`(x_{\min} - x)/u_x` if :math:`u_x < 0`, :math:`\infty` if :math:`u_x = 0`
(likewise :math:`t_y`). Poses outside the rectangle are not rejected; their readings are still
clipped to :math:`[0, r_{\max}]`.

Everything is broadcast over (poses, beams, circles) with numpy; there are no Python loops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from numbers import Integral, Real

import numpy as np

__all__ = ["RangeFinder"]

_TWO_PI = 2.0 * np.pi
# Walls in the order (xmin, xmax, ymin, ymax): pose coordinate, sign and outward normal.
_WALL_AXIS = np.array([0, 0, 1, 1])
_WALL_SIGN = np.array([-1.0, 1.0, -1.0, 1.0])
_WALL_NORMALS_T = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])  # rows n_k


@dataclass(frozen=True)
class RangeFinder:
    """Range finder with ``n_beams`` beams evenly spread over a field of view ``fov``.

    Attributes
    ----------
    n_beams:
        Number of beams, an integer ``>= 1``.
    fov:
        Total angular width in radians, ``0 < fov <= 2*pi``. Beam angles (body frame, 0 =
        heading, counter-clockwise positive) are evenly spaced over ``[-fov/2, fov/2]``
        including both ends (so an odd ``n_beams`` has a beam at 0); ``n_beams == 1`` gives a
        single beam at 0. For ``fov == 2*pi`` the ``+pi`` end is dropped (it coincides with
        ``-pi``): angles ``-pi + 2*pi*k/n_beams``, so an *even* ``n_beams`` has a beam at 0.
    max_range:
        Maximum range in metres, ``> 0``; readings are clipped to ``[0, max_range]``.
    noise_std:
        Standard deviation (metres, ``>= 0``) of additive Gaussian noise, applied before
        clipping. Requires an explicit ``rng`` in :meth:`scan` when positive.
    """

    n_beams: int = 9
    fov: float = np.pi
    max_range: float = 5.0
    noise_std: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.n_beams, bool) or not isinstance(self.n_beams, Integral):
            raise ValueError(f"n_beams must be an integer >= 1, got {self.n_beams!r}")
        if self.n_beams < 1:
            raise ValueError(f"n_beams must be an integer >= 1, got {self.n_beams!r}")
        for name in ("fov", "max_range", "noise_std"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, Real) or not np.isfinite(value):
                raise ValueError(f"{name} must be a finite real number, got {value!r}")
        if not 0.0 < self.fov <= _TWO_PI * (1.0 + 1e-12):
            raise ValueError(f"fov must satisfy 0 < fov <= 2*pi (radians), got {self.fov!r}")
        if not self.max_range > 0.0:
            raise ValueError(f"max_range must be > 0 (metres), got {self.max_range!r}")
        if not self.noise_std >= 0.0:
            raise ValueError(f"noise_std must be >= 0 (metres), got {self.noise_std!r}")

    @cached_property
    def _beams(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Read-only beam angles ``(n,)``, unit vectors ``(n, 2)`` and phases ``(n, 2)``.

        ``cos(theta + phase)`` is the world-frame unit vector of each beam for heading theta.
        """
        n = int(self.n_beams)
        half = 0.5 * float(self.fov)
        if n == 1:
            angles = np.zeros(1)
        elif self.fov >= _TWO_PI * (1.0 - 1e-12):
            angles = np.linspace(-half, half, n, endpoint=False)
        else:
            angles = np.linspace(-half, half, n)
        unit = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        phase = np.stack([angles, angles - 0.5 * np.pi], axis=-1)
        for arr in (angles, unit, phase):
            arr.setflags(write=False)
        return angles, unit, phase

    def angles(self) -> np.ndarray:
        """Body-frame beam angles, shape ``(n_beams,)``, radians, increasing."""
        return self._beams[0].copy()

    def scan(
        self,
        poses: object,
        circles: object,
        bounds: object,
        *,
        mask: object | None = None,
        rng: np.random.Generator | None = None,
    ) -> np.ndarray:
        r"""Range readings for one pose or a batch of poses (see the module docstring).

        Parameters
        ----------
        poses:
            ``(3,)`` ``[x, y, heading]`` or ``(B, 3)``.
        circles:
            ``(m, 3)`` rows ``[cx, cy, r]`` shared by all poses, or ``(B, m, 3)`` per pose
            (batch only); ``m`` may be 0. Unmasked rows must be finite with ``r >= 0``.
        bounds:
            ``(4,)`` ``(xmin, xmax, ymin, ymax)``, or ``(B, 4)`` per pose (batch only). An
            infinite entry means no wall on that side.
        mask:
            Optional boolean ``(m,)`` or ``(B, m)`` (batch only); True = obstacle present.
            Masked-out rows are ignored entirely, whatever their values (NaN included), so
            scenes with different obstacle counts can be padded into one array.
        rng:
            ``numpy.random.Generator``; required when ``noise_std > 0``, unused otherwise.

        Returns
        -------
        np.ndarray
            float64 readings in ``[0, max_range]``: ``(n_beams,)`` for a single pose,
            ``(B, n_beams)`` for a batch.
        """
        if self.noise_std > 0.0:
            if rng is None:
                raise ValueError(
                    f"rng is required when noise_std > 0 (noise_std={self.noise_std!r}); "
                    "pass rng=np.random.default_rng(seed)"
                )
            if not isinstance(rng, np.random.Generator):
                raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng)!r}")

        pose = np.asarray(poses, dtype=np.float64)
        single = pose.ndim == 1
        if single:
            if pose.shape != (3,):
                raise ValueError(
                    f"poses must have shape (3,) or (B, 3) [x, y, heading], got {pose.shape}"
                )
            pose = pose[None, :]
        elif pose.ndim != 2 or pose.shape[1] != 3:
            raise ValueError(
                f"poses must have shape (3,) or (B, 3) [x, y, heading], got {pose.shape}"
            )
        # The sum is a cheap screen (finite entries can only overflow it when huge).
        if not math.isfinite(float(pose.sum())) and not np.isfinite(pose).all():
            raise ValueError("poses must be finite")
        n_pose = pose.shape[0]

        circ, valid = self._circles(circles, mask, n_pose, single)
        box = self._bounds(bounds, n_pose, single)

        # Beam directions u[b, k] = (cos(theta_b + phi_k), sin(theta_b + phi_k)), (B, n, 2).
        n_beam = int(self.n_beams)
        _, unit, phase = self._beams
        if n_pose * n_beam <= 256:  # few beams: one cos call, sin(a) = cos(a - pi/2)
            u = np.cos(pose[:, 2, None, None] + phase)
        else:  # many beams: rotate the body-frame unit vectors, u = unit @ R(theta)^T
            ch, sh = np.cos(pose[:, 2]), np.sin(pose[:, 2])
            rot_t = np.empty((n_pose, 2, 2))
            rot_t[:, 0, 0] = ch
            rot_t[:, 0, 1] = sh
            rot_t[:, 1, 0] = -sh
            rot_t[:, 1, 1] = ch
            u = unit @ rot_t
        u_flat = u.reshape(-1, 2).T  # (2, B*n)
        # Intermediate arrays put the reduced axis (walls, circles) first, so the min over it
        # is an elementwise minimum of contiguous (B, n) slabs.

        # Candidate hit distances, one (B, n) slab per wall and per circle, inf = no hit.
        m = circ.shape[1]
        t = np.full((4 + m, n_pose, n_beam), np.inf)

        # Walls: distance d_k >= 0 to wall k along its outward normal n_k, closing speed
        # c_k = u . n_k, t_k = d_k / c_k for c_k > 0.
        d = ((box - pose[:, _WALL_AXIS]) * _WALL_SIGN).T[:, :, None]  # (4, B, 1)
        c = (_WALL_NORMALS_T @ u_flat).reshape(4, n_pose, n_beam)
        np.divide(d, c, out=t[:4], where=c > 0.0)

        # Circles: b = u . w, q = |w|^2 - r^2, hit at b - sqrt(b^2 - q) if b >= 0, b^2 >= q.
        if m > 0:
            w = circ[:, :, :2] - pose[:, None, :2]  # (B, m, 2)
            w2 = w * w
            q = (w2[:, :, 0] + w2[:, :, 1] - circ[:, :, 2] ** 2).T  # (m, B)
            if valid is not None:
                q = np.where(valid.T, q, np.inf)  # masked: b^2 - q = -inf, never a hit
            if circ.shape[0] == 1:  # shared: b = c . u - o . u, one matrix product
                o_u = np.matmul(u, pose[:, :2, None])[:, :, 0]  # (B, n)
                bb = (circ[0, :, :2] @ u_flat).reshape(m, n_pose, n_beam) - o_u
            else:
                bb = np.ascontiguousarray(np.matmul(w, u.transpose(0, 2, 1)).transpose(1, 0, 2))
            disc = bb * bb
            disc -= q[:, :, None]  # (m, B, n)
            hit = (disc >= 0.0) & (bb >= 0.0)
            t_circ = t[4:]
            np.sqrt(disc, out=t_circ, where=hit)
            np.subtract(bb, t_circ, out=t_circ, where=hit)
        ranges = np.minimum.reduce(t, axis=0)  # (B, n)
        if m > 0:
            ranges[(q <= 0.0).any(axis=0)] = 0.0  # inside or on a circle

        if self.noise_std > 0.0:
            assert rng is not None
            ranges += rng.normal(0.0, self.noise_std, size=ranges.shape)
        np.minimum(ranges, self.max_range, out=ranges)
        np.maximum(ranges, 0.0, out=ranges)
        return ranges[0] if single else ranges

    # ----------------------------------------------------------------------------------
    @staticmethod
    def _circles(
        circles: object, mask: object | None, n_pose: int, single: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Validate ``circles``/``mask``; return ``(B or 1, m, 3)`` circles and the mask.

        Masked-out rows are replaced by zeros so that no NaN or inf can reach the arithmetic.
        The returned mask is ``None`` (all present) or boolean broadcastable to ``(B, m)``.
        """
        circ = np.asarray(circles, dtype=np.float64)
        if circ.size == 0 and circ.ndim < 2:
            circ = np.zeros((0, 3))
        if circ.ndim == 2 and circ.shape[1] == 3:
            circ = circ[None]
        elif circ.ndim == 3 and circ.shape[2] == 3 and not single:
            if circ.shape[0] != n_pose:
                raise ValueError(
                    f"per-pose circles must have shape (B, m, 3) with B={n_pose} poses, "
                    f"got {circ.shape}"
                )
        else:
            expect = "(m, 3)" if single else "(m, 3) or (B, m, 3)"
            raise ValueError(
                f"circles must have shape {expect} with rows [cx, cy, r], got {circ.shape}"
            )
        m = circ.shape[1]

        valid: np.ndarray | None = None
        if mask is not None:
            valid = np.asarray(mask)
            if valid.dtype != np.bool_:
                raise ValueError(f"mask must be a boolean array, got dtype {valid.dtype}")
            if valid.shape == (m,):
                valid = valid[None, :]
            elif single or valid.shape != (n_pose, m):
                expect = f"({m},)" if single else f"({m},) or ({n_pose}, {m})"
                raise ValueError(f"mask must have shape {expect}, got {valid.shape}")
            circ = np.where(valid[:, :, None], circ, 0.0)

        if m and not (math.isfinite(float(circ.sum())) and circ[:, :, 2].min() >= 0.0):
            bad = ~np.isfinite(circ).all(axis=2) | ~(circ[:, :, 2] >= 0.0)
            if not bad.any():  # the sum overflowed on huge but finite entries
                return circ, valid
            idx = tuple(int(v) for v in np.argwhere(bad)[0])
            where = f"circles[{idx[1]}]" if circ.shape[0] == 1 else f"circles[{idx[0]}, {idx[1]}]"
            raise ValueError(
                f"{where} must be finite with radius >= 0, got {circ[idx].tolist()}; "
                "mask it out (mask=...) if it is padding"
            )
        return circ, valid

    @staticmethod
    def _bounds(bounds: object, n_pose: int, single: bool) -> np.ndarray:
        """Validate ``bounds``; return ``(B or 1, 4)``."""
        box = np.asarray(bounds, dtype=np.float64)
        if box.shape == (4,):
            xmin, xmax, ymin, ymax = box.tolist()
            if not (xmin < xmax and ymin < ymax):  # False for NaN
                raise ValueError(
                    f"bounds need xmin < xmax and ymin < ymax (no NaN), got {box.tolist()}"
                )
            return box[None, :]
        if single or box.shape != (n_pose, 4):
            expect = "(4,)" if single else f"(4,) or ({n_pose}, 4)"
            raise ValueError(
                f"bounds must have shape {expect} (xmin, xmax, ymin, ymax), got {box.shape}"
            )
        ok = (box[:, 0] < box[:, 1]) & (box[:, 2] < box[:, 3])  # False for NaN
        if not ok.all():
            row = int(np.flatnonzero(~ok)[0])
            raise ValueError(
                f"bounds[{row}] needs xmin < xmax and ymin < ymax (no NaN), got {box[row].tolist()}"
            )
        return box
