"""Planar navigation among circular obstacles: ``Nav2D`` (unicycle) and ``AUV2D``.

Observation (all in [-1, 1], float32): ``n_beams`` ranges divided by the sensor's
maximum range; goal distance divided by the workspace diagonal; sine and cosine of the
goal bearing in the body frame; then velocity features — for the unicycle the previous
normalised action, for the AUV surge, sway and yaw rate relative to the water divided by
their scales (``NavEnvConfig.velocity_obs`` adds or substitutes the velocity over ground);
with ``NavEnvConfig.sonar_memory > 0``, last, ``memory_sectors`` remembered ranges all
around the robot (see that option).

Action: a normalised Box ``[-1, 1]^2`` mapped affinely onto the model's input bounds
(finite out-of-range actions are clipped; NaN or inf raise ``ValueError``).

Constants (SI units):

``Nav2D-v0``
  10 m x 10 m walled workspace, 4-8 obstacles of radius 0.3-0.8 m, start and goal at
  least 5 m apart; robot radius 0.15 m, safety margin 0.1 m, goal tolerance 0.3 m;
  unicycle with speed in [-0.25, 1.0] m/s and yaw rate in [-2, 2] rad/s, dt = 0.1 s;
  16-beam 360-degree range finder, 3 m range, noise-free; 300 steps.

``AUV2D-v0`` (the CAC paper's HoloOcean task in 2-D)
  20 m x 20 m walled basin, 6-10 obstacles of radius 0.5-1.5 m, random start and goal at
  least 10 m apart; vehicle disc radius 0.4 m (a 1.6 m torpedo seen from above is
  treated as its turning disc), safety margin 0.2 m, goal tolerance 0.6 m;
  :class:`~safenav.models.AUV3DOF` with default parameters, dt = 0.1 s; 9-beam forward
  sonar over 180 degrees, 8 m range, Gaussian noise 0.05 m; a constant ocean current
  per episode with speed uniform in [0, 0.2] m/s and uniform direction; 600 steps.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from numbers import Integral
from typing import ClassVar

import gymnasium as gym
import numpy as np

from safenav.barriers import DistanceCLF, NavBarrier, nav_clearance
from safenav.envs.base import BatchSim, EnvConfig, SafeEnv
from safenav.models import AUV3DOF, ControlAffineModel, Unicycle
from safenav.scene import Scene, SceneConfig, generate_scene
from safenav.sensors import RangeFinder

__all__ = ["VELOCITY_OBS", "AUV2DEnv", "Nav2DEnv", "NavEnvConfig", "NavSim"]

VELOCITY_OBS = ("water", "ground", "both")
"""Choices of ``NavEnvConfig.velocity_obs``."""


@dataclass(frozen=True)
class NavEnvConfig(EnvConfig):
    """Configuration of a navigation task (see the module docstring for the defaults)."""

    robot: str = "unicycle"
    """Dynamics: 'unicycle' or 'auv'."""
    scene: SceneConfig = field(default_factory=SceneConfig)
    """Scene generator settings."""
    sensor: RangeFinder = field(default_factory=lambda: RangeFinder(16, 2 * np.pi, 3.0, 0.0))
    """Range finder."""
    dt: float = 0.1
    """Simulation step, s."""
    current_max: float = 0.0
    """AUV only: maximum ocean-current speed, m/s (uniform in [0, current_max])."""
    auv_speed_scale: tuple[float, float, float] = (1.6, 0.5, 0.6)
    """AUV only: (u, v, r) scales that normalise the velocity observation."""
    velocity_obs: str = "water"
    """AUV only: what the velocity features measure. ``"water"`` (the default): surge, sway
    and yaw rate relative to the water, as the dynamics state holds them; the ocean current
    is then unobservable from one observation. ``"ground"``: surge and sway over the ground
    in the body frame (a Doppler velocity log in bottom lock), and yaw rate. ``"both"``: the
    water-relative features followed by the two over-ground ones (5 features), from which
    the current in the body frame is their difference. Over-ground velocity uses the surge
    and sway scales of ``auv_speed_scale``."""
    approach_start: tuple[float, float] | None = None
    """Risk-varied starts (calibration studies): when set to ``(gap_low, gap_high)``, the
    start pose is moved to a gap uniform in that range (metres) outside the safe set
    (``h = gap``) of one of the scene's obstacles drawn uniformly, facing its centre
    within +-30 degrees. Draws that leave the safe set of anything else, or land within
    the goal tolerance, or from which the goal is unreachable, are redrawn (up to 32 times;
    then the scene's own start is kept).
    None (the default) keeps the scene generator's start."""
    approach_prob: float = 1.0
    """Probability that an episode's start is moved by ``approach_start`` (exploring starts
    in training: the other episodes keep the generator's start)."""
    start_speed: float = 0.0
    """AUV only: initial surge speed uniform in ``[0, start_speed]`` m/s (default: at rest)."""
    sonar_memory: int = 0
    """Sonar memory, in steps (0, the default: off). When positive, the range finder's
    returns of the last ``sonar_memory`` observations (the current one included) are kept
    as points in the world frame and the observation gains ``memory_sectors`` features:
    for each equal body-frame sector around the robot (sector ``k`` spans bearings
    ``[-pi + k w, -pi + (k + 1) w)``, ``w = 2 pi / memory_sectors``), the distance from
    the robot's centre to the nearest remembered return, divided by the sensor's maximum
    range (1: nothing remembered there). A reading counts as a return when it is shorter
    than ``max_range - 3 noise_std``. The memory starts empty with each episode and after
    :meth:`NavSim.set_state`. It lets a forward-looking sonar's policy know what it has
    turned or backed away from; it assumes the vehicle knows its own displacement and
    heading change over the window (dead reckoning), which the simulation gives exactly."""
    memory_sectors: int = 8
    """Number of body-frame sectors of the sonar memory features (with ``sonar_memory``)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.robot not in ("unicycle", "auv"):
            raise ValueError(f"robot must be 'unicycle' or 'auv', got {self.robot!r}")
        if not self.dt > 0:
            raise ValueError(f"dt must be > 0, got {self.dt}")
        if not self.current_max >= 0:
            raise ValueError(f"current_max must be >= 0, got {self.current_max}")
        if self.robot == "unicycle" and self.current_max > 0:
            raise ValueError("current_max applies to robot='auv' only; set it to 0")
        if self.approach_start is not None:
            gap = tuple(float(g) for g in self.approach_start)
            if len(gap) != 2 or not 0 <= gap[0] <= gap[1]:
                raise ValueError("approach_start must be (gap_low, gap_high) with "
                                 f"0 <= gap_low <= gap_high, got {self.approach_start}")
            object.__setattr__(self, "approach_start", gap)
        if not 0.0 <= self.approach_prob <= 1.0:
            raise ValueError(f"approach_prob must lie in [0, 1], got {self.approach_prob}")
        if not self.start_speed >= 0:
            raise ValueError(f"start_speed must be >= 0, got {self.start_speed}")
        if self.velocity_obs not in VELOCITY_OBS:
            raise ValueError(f"velocity_obs must be one of {VELOCITY_OBS}, "
                             f"got {self.velocity_obs!r}")
        if self.robot == "unicycle" and self.velocity_obs != "water":
            raise ValueError("velocity_obs applies to robot='auv' only (the unicycle observes "
                             "its previous action); leave it 'water'")
        for name in ("sonar_memory", "memory_sectors"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, Integral) or value < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.memory_sectors < 1:
            raise ValueError(f"memory_sectors must be >= 1, got {self.memory_sectors}")
        if self.robot == "unicycle" and self.start_speed > 0:
            raise ValueError("start_speed applies to robot='auv' only (the unicycle has no "
                             "velocity state); set it to 0")


class NavSim(BatchSim):
    """Batched navigation: padded obstacle arrays, vectorised dynamics and sensing."""

    def __init__(self, config: NavEnvConfig, n: int) -> None:
        super().__init__(config, n)
        sc = config.scene
        if config.robot == "unicycle":
            self.base_model: ControlAffineModel = Unicycle(dt=config.dt)
        else:
            self.base_model = AUV3DOF(dt=config.dt)
        self.model = self.base_model
        m, sd = self.base_model.control_dim, self.base_model.state_dim
        self.max_obstacles = sc.n_obstacles[1]
        self.circles = np.zeros((n, self.max_obstacles, 3))
        self.mask = np.zeros((n, self.max_obstacles), dtype=bool)
        self.bounds = np.tile(np.asarray(sc.bounds, dtype=float), (n, 1))
        self.goals = np.zeros((n, 2))
        self.states = np.zeros((n, sd))
        self.last_action = np.zeros((n, m))
        self.currents = np.zeros((n, 2))
        self.h = np.zeros(n)
        self.l = np.zeros(n)
        self.clearance = np.zeros(n)
        self.scenes: list[Scene | None] = [None] * n
        self._published: dict[tuple[str, int], object] = {}
        self._exact_sensor = dataclasses.replace(config.sensor, noise_std=0.0)
        xmin, xmax, ymin, ymax = sc.bounds
        self.diagonal = float(np.hypot(xmax - xmin, ymax - ymin))
        self.n_vel = m if config.robot == "unicycle" else (5 if config.velocity_obs == "both"
                                                            else 3)
        k, b = config.sonar_memory, config.sensor.n_beams
        self.memory_points = np.zeros((n, k, b, 2))   # world-frame returns, newest first
        self.memory_valid = np.zeros((n, k, b), dtype=bool)
        self._beam_angles = config.sensor.angles()
        dim = b + 3 + self.n_vel + (config.memory_sectors if k else 0)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (dim,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (m,), dtype=np.float32)
        self._ctrl_mid = 0.5 * (self.base_model.u_high + self.base_model.u_low)
        self._ctrl_half = 0.5 * (self.base_model.u_high - self.base_model.u_low)

    # -- mapping between normalised actions and physical controls ----------------------
    def action_to_control(self, a: np.ndarray) -> np.ndarray:
        return self._ctrl_mid + self._ctrl_half * np.clip(a, -1.0, 1.0)

    def control_to_action(self, u: np.ndarray) -> np.ndarray:
        return np.clip((u - self._ctrl_mid) / self._ctrl_half, -1.0, 1.0)

    # -- episodes ---------------------------------------------------------------------
    def start_rows(self, rows, rngs) -> None:
        cfg: NavEnvConfig = self.config
        self._published.clear()
        for i, rng in zip(rows, rngs, strict=True):
            scene = generate_scene(cfg.scene, rng)
            if cfg.approach_start is not None and (
                    cfg.approach_prob >= 1.0 or rng.uniform() < cfg.approach_prob):
                scene = _approach_start(scene, cfg.approach_start, rng)
            self.scenes[i] = scene
            k = len(scene.obstacles)
            self.circles[i] = 0.0
            self.circles[i, :k] = scene.obstacles
            self.mask[i] = False
            self.mask[i, :k] = True
            self.goals[i] = scene.goal
            self.states[i] = 0.0
            self.states[i, :3] = scene.start
            if cfg.start_speed > 0:
                self.states[i, 3] = rng.uniform(0.0, cfg.start_speed)
            self.last_action[i] = 0.0
            self.memory_valid[i] = False
            if cfg.current_max > 0:
                speed = rng.uniform(0.0, cfg.current_max)
                angle = rng.uniform(-np.pi, np.pi)
                self.currents[i] = speed * np.array([np.cos(angle), np.sin(angle)])
        if cfg.current_max > 0:
            self.model = self.base_model.with_params(current=self.currents.copy())
        self._update_geometry(rows)

    def _update_geometry(self, rows=None) -> None:
        sel = slice(None) if rows is None else rows
        sc = self.config.scene
        pos = self.states[sel, :2]
        clear = nav_clearance(pos, self.circles[sel], self.bounds[sel], sc.robot_radius,
                              self.mask[sel])
        self.clearance[sel] = clear.min(axis=-1)
        self.h[sel] = self.clearance[sel] - sc.safety_margin
        self.l[sel] = np.hypot(*(pos - self.goals[sel]).T)

    def apply(self, actions: np.ndarray) -> None:
        self.states = self.model.step(self.states, self.action_to_control(actions))
        self.last_action = actions
        self._update_geometry()

    def goal_reached(self) -> np.ndarray:
        return self.l <= self.config.scene.goal_tolerance

    def set_state(self, i: int, state: np.ndarray) -> None:
        self.states[i] = state
        self.last_action[i] = 0.0
        self.memory_valid[i] = False
        self._update_geometry(np.array([i]))

    def observe(self, rng, rows=None) -> np.ndarray:
        cfg: NavEnvConfig = self.config
        sel = slice(None) if rows is None else rows
        st = self.states[sel]
        sensor = cfg.sensor if rng is not None else self._exact_sensor
        ranges = sensor.scan(st[:, :3], self.circles[sel], self.bounds[sel],
                             mask=self.mask[sel], rng=rng)
        delta = self.goals[sel] - st[:, :2]
        bearing = np.arctan2(delta[:, 1], delta[:, 0]) - st[:, 2]
        if cfg.robot == "unicycle":
            vel = self.last_action[sel]
        else:
            scale = np.asarray(cfg.auv_speed_scale)
            vel = st[:, 3:6] / scale
            if cfg.velocity_obs != "water":
                # Over-ground velocity in the body frame: (u, v) plus R(psi)^T V_c.
                c, s_ = np.cos(st[:, 2]), np.sin(st[:, 2])
                cur = self.currents[sel]
                ground = np.stack([st[:, 3] + c * cur[:, 0] + s_ * cur[:, 1],
                                   st[:, 4] - s_ * cur[:, 0] + c * cur[:, 1]], axis=1)
                ground = ground / scale[:2]
                vel = (np.concatenate([ground, vel[:, 2:]], axis=1)
                       if cfg.velocity_obs == "ground" else np.concatenate([vel, ground], axis=1))
        parts = [ranges / cfg.sensor.max_range, (self.l[sel] / self.diagonal)[:, None],
                 np.sin(bearing)[:, None], np.cos(bearing)[:, None], vel]
        if cfg.sonar_memory:
            parts.append(self._remember(st, ranges, sel))
        obs = np.concatenate(parts, axis=1)
        return np.clip(obs, -1.0, 1.0).astype(np.float32)

    def _remember(self, st: np.ndarray, ranges: np.ndarray, sel) -> np.ndarray:
        """Push this scan's returns into the rows' memory; the sector features (config)."""
        cfg: NavEnvConfig = self.config
        sensor, n_sec = cfg.sensor, cfg.memory_sectors
        world = st[:, 2:3] + self._beam_angles                       # (m, beams)
        points = st[:, None, :2] + ranges[..., None] * np.stack(
            [np.cos(world), np.sin(world)], axis=-1)
        pts, ok = self.memory_points[sel], self.memory_valid[sel]   # copies when sel is rows
        pts[:, 1:], ok[:, 1:] = pts[:, :-1].copy(), ok[:, :-1].copy()
        pts[:, 0], ok[:, 0] = points, ranges < sensor.max_range - 3.0 * sensor.noise_std
        self.memory_points[sel], self.memory_valid[sel] = pts, ok
        m, b = ranges.shape
        rel = pts.reshape(m, -1, 2) - st[:, None, :2]
        dist = np.hypot(rel[..., 0], rel[..., 1])
        bearing = np.arctan2(rel[..., 1], rel[..., 0]) - st[:, 2:3]
        # The current scan's returns lie on the beams: their range and bearing are known
        # exactly (a beam on a sector boundary must not change sides with rounding).
        dist[:, :b], bearing[:, :b] = ranges, self._beam_angles
        dist = np.where(ok.reshape(m, -1), dist, np.inf)
        sector = (np.floor((bearing / (2.0 * np.pi) + 0.5) % 1.0 * n_sec).astype(int)
                  .clip(0, n_sec - 1))
        nearest = np.where(sector[..., None] == np.arange(n_sec), dist[..., None], np.inf)
        return np.minimum(nearest.min(axis=1), sensor.max_range) / sensor.max_range

    # -- what a single environment publishes -----------------------------------------
    def _publish(self, kind: str, i: int, build):
        """The episode's model/barrier/CLF, built once per episode and row."""
        key = (kind, int(i))
        if key not in self._published:
            self._published[key] = build()
        return self._published[key]

    def episode_model(self, i: int) -> ControlAffineModel:
        if self.config.current_max > 0:
            return self._publish("model", i, lambda: self.base_model.with_params(
                current=tuple(self.currents[i])))
        return self.base_model

    def episode_scene(self, i: int) -> Scene:
        return self.scenes[i]

    def episode_barrier(self, i: int) -> NavBarrier:
        s = self.scenes[i]
        return self._publish("barrier", i, lambda: NavBarrier(
            s.obstacles, s.bounds, s.robot_radius, s.safety_margin, self.base_model.state_dim))

    def episode_clf(self, i: int) -> DistanceCLF:
        return self._publish("clf", i, lambda: DistanceCLF(self.scenes[i].goal, (0, 1)))

    def shortest_path_length(self, i: int) -> float:
        return self.scenes[i].shortest_path_length()

    def render(self, i: int, trace: np.ndarray) -> np.ndarray:
        from safenav.envs.render import render_nav

        cfg: NavEnvConfig = self.config
        pose = self.states[i, :3]
        ranges = self._exact_sensor.scan(pose, self.circles[i], self.bounds[i],
                                         mask=self.mask[i])
        return render_nav(self.scenes[i], pose, ranges, cfg.sensor.angles(), trace[:, :2])


def _approach_start(scene: Scene, gap: tuple[float, float], rng) -> Scene:
    """``scene`` with its start moved next to an obstacle (``NavEnvConfig.approach_start``)."""
    obs = scene.obstacles
    if len(obs) == 0:
        return scene
    for _ in range(32):
        cx, cy, r = obs[rng.integers(len(obs))]
        phi = rng.uniform(-np.pi, np.pi)
        d = r + scene.inflation + rng.uniform(*gap)
        p = np.array([cx + d * np.cos(phi), cy + d * np.sin(phi)])
        h = nav_clearance(p, obs, scene.bounds, scene.robot_radius).min() - scene.safety_margin
        if h >= 0 and np.hypot(*(p - scene.goal)) > scene.goal_tolerance:
            heading = phi + np.pi + rng.uniform(-np.pi / 6, np.pi / 6)
            heading = (heading + np.pi) % (2 * np.pi) - np.pi
            moved = dataclasses.replace(scene, start=np.array([p[0], p[1], heading]))
            if np.isfinite(moved.shortest_path_length()):
                return moved
    return scene


_NAV2D = NavEnvConfig()

_AUV2D = NavEnvConfig(
    robot="auv",
    max_steps=600,
    scene=SceneConfig(
        bounds=(0.0, 20.0, 0.0, 20.0), n_obstacles=(6, 10), radius_range=(0.5, 1.5),
        min_start_goal_distance=10.0, min_clearance=0.5, robot_radius=0.4,
        safety_margin=0.2, goal_tolerance=0.6,
    ),
    sensor=RangeFinder(9, np.pi, 8.0, 0.05),
    current_max=0.2,
)


class Nav2DEnv(SafeEnv):
    """``safenav/Nav2D-v0``: unicycle among circular obstacles with a range finder."""

    sim_class: ClassVar[type[BatchSim]] = NavSim
    default_config: ClassVar[NavEnvConfig] = _NAV2D


class AUV2DEnv(SafeEnv):
    """``safenav/AUV2D-v0``: planar AUV with 9-beam sonar, random scenes and currents."""

    sim_class: ClassVar[type[BatchSim]] = NavSim
    default_config: ClassVar[NavEnvConfig] = _AUV2D
