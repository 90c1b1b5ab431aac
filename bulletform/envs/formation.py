"""``bulletform/Formation-v0``: triangulation formation of N P3-DX robots (paper section 2)."""

from __future__ import annotations

import numbers

from bulletform.constants import D_STAR_M
from bulletform.envs.base import FormationEnvBase
from bulletform.tasks import Triangulation


class FormationEnv(FormationEnvBase):
    """Triangulation formation: every Gabriel-graph edge at ``d_star`` metres.

    ## Description
    ``num_robots`` differential-drive robots (Pioneer P3-DX shape, ``urdf/p3dx.urdf``) in a
    pybullet DIRECT world, each carrying an emulated Velodyne VLP-16. Robots communicate over
    the Gabriel graph of their true positions.

    ## Action Space
    ``Box(-1, 1, (N, 2), float32)``: normalised wheel speeds ``[u_L, u_R]``; 1 = ``max_wheel_speed``
    m/s. Wrong shape, NaN or inf raise ``ValueError``; finite values outside [-1, 1] are clipped.

    ## Observation Space
    ``Dict``:

    | key | dtype, shape | meaning |
    |---|---|---|
    | ``occupancy`` | uint8 (N, 100, 100) | robot i's egocentric map from its own LIDAR: cell [a, b] covers body x in [(a-50)/10, (a-49)/10) m (forward), y in [(b-50)/10, (b-49)/10) m (left); 1 = occupied |
    | ``gso`` | float32 (N, N) | graph shift operator: 0/1 Gabriel adjacency, symmetric, zero diagonal |

    ## Rewards
    ``-formation_error`` where ``formation_error = E_g / d*`` (mean over Gabriel edges of
    ``| |p_i - p_j| - d* |``, divided by d*). With ``reward="robot"`` the reward is the same and
    ``info["robot_reward"]`` (float32 (N,)) adds one per robot: minus the mean error of its own
    Gabriel edges over d*, minus 1 at each step it touches another robot
    (:func:`bulletform.rewards.robot_rewards`).

    ## Starting State
    Positions uniform in a disc of ``start_radius`` m, at least 0.65 m apart: by default 5 m (the
    paper's) for N <= 20 and 5·√(N/20) m above, which keeps the density of 20 robots in 5 m
    (``envs.starts.start_radius_for``); a team that cannot be placed raises ``ValueError`` naming N,
    the radius and the spacing. Headings uniform in [0, 2π). ``reset(options={"positions": (N, 2), "headings": (N,)})``
    overrides either; ``options={"impairments": {...}}`` sets that episode's impairments.

    ## Episode End
    Never terminates; truncation by ``max_episode_steps`` (1200 = 60 s when made with ``gymnasium.make``).

    ## Info
    ``positions (N, 2)`` m, ``headings (N,)`` rad, ``expert_action (N, 2)`` (the teacher chosen by ``expert``), ``formation_error``,
    ``time`` s, ``landmark_mask (N,)``, ``edges`` (the Gabriel edges, i < j, as an
    :class:`~bulletform.envs.observation.EdgeList`: it reads like an ``(E, 2)`` int array, and is not an
    ndarray so that Gymnasium's vector envs, which stack ndarray entries, keep it as an object),
    ``num_edges`` (E).

    ## Arguments
    ``num_robots`` (5, any integer >= 2), ``d_star`` (2.0 m), ``dt`` (0.05 s), ``max_wheel_speed``
    (1.2 m/s), ``lidar`` (:class:`~bulletform.sim.lidar.LidarConfig` or dict), ``render_mode``
    (None or "rgb_array"), ``observe`` (True; False skips the LIDAR and returns empty maps),
    ``start_radius`` (None = 5 m up to 20 robots, 5·√(N/20) m above), ``physics_hz`` (120), ``solver_iterations`` (20, per physics substep),
    ``render_size`` (480 px), ``landmark_body``
    ("robot", the paper's stationary P3-DX; or "beacon", a stationary P3-DX carrying a drum of
    radius 0.4 m at 0.40-0.80 m height that other robots' LIDARs tell apart from a robot — it
    matters only for the line and circle tasks, whose landmarks it shapes; ``urdf/README.md``),
    ``map_frame`` ("body", the paper's egocentric maps; "world", each map turned to world axes
    by its robot's heading, as with a compass: ``occupancy.to_world_frame``; or "compass", the
    egocentric map with a mark on its border towards world +x: ``occupancy.add_compass``).
    ``expert`` ("lattice", the default: :class:`~bulletform.experts.LatticeExpert`, eq. (7) plus
    an attraction to a fitted triangular-lattice patch, which does not stall at any N up to 50;
    or "paper", eq. (7) alone, :class:`~bulletform.experts.TriangulationExpert`, which stalls in
    lattice defects from about 12 robots on, ``docs/experiments.md``; or "switched", eq. (7) up to
    9 mobile robots and the lattice expert above, ``tasks.SWITCH_ABOVE``).
    ``reward`` ("team"; or "robot", which adds ``info["robot_reward"]``, see Rewards).
    ``impairments`` (None; a dict or :class:`~bulletform.impairments.Impairments`): seeded faults
    drawn from a stream the env derives from its seed (``dead_rings``, ``spurious_rate``,
    ``map_latency_steps``, ``wheel_noise_std_mps``, ``wheel_bias_std_mps``, ``stops``; with
    ``stops``, ``info["stopped"] (N,)`` says whose motors are dead); off, the env is as without.
    Unknown keywords raise ``TypeError``; an unknown ``landmark_body``, ``map_frame`` or
    ``expert`` raises ``ValueError``.

    ## Version History
    * v0: initial version.
    * v0, 2026-12-17 (commit a9d10bd): physics at 120 Hz with 20 solver iterations (was 240 Hz, 50) and the
      P3-DX's centre of mass 5 cm behind the axle (was on it, so the robot tipped onto its nose);
      trajectories differ from earlier ones. ``physics_hz=240, solver_iterations=50`` restores
      the former settings, the former URDF is in git history (``urdf/README.md``).
    * v0, 2026-12-19: ``info["expert_action"]`` comes from the ``expert`` keyword, "lattice" by
      default (was eq. (7), now ``expert="paper"``); random starts above 20 robots use a disc
      of 5·√(N/20) m (was 5 m); starts up to 20 robots are unchanged.
    * v0, 2026-12-19: the ``impairments`` keyword (default off: observations and dynamics
      unchanged).
    * v0, 2026-12-18: ``info["edges"]`` is an ``EdgeList`` (was an ndarray of varying shape, which
      ``gymnasium.make_vec`` could not stack) and ``info["num_edges"]`` is new; observations
      and dynamics unchanged.

    ## Example
    >>> import gymnasium as gym, bulletform
    >>> env = gym.make("bulletform/Formation-v0", num_robots=6)
    >>> obs, info = env.reset(seed=0)
    >>> obs["occupancy"].shape, obs["gso"].shape
    ((6, 100, 100), (6, 6))
    >>> obs, reward, terminated, truncated, info = env.step(info["expert_action"])
    >>> env.close()
    """

    def __init__(
        self, num_robots: int = 5, d_star: float = D_STAR_M, expert: str = "lattice", **common
    ):
        if (
            isinstance(num_robots, bool)
            or not isinstance(num_robots, numbers.Integral)
            or num_robots < 2
        ):
            raise ValueError(f"num_robots must be an integer >= 2, got {num_robots!r}")
        if not d_star > 0:
            raise ValueError(f"d_star must be positive, got {d_star!r}")
        super().__init__(Triangulation(int(num_robots), d_star, expert), **common)
