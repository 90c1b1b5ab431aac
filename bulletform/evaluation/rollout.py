"""One closed-loop trial: an env, a controller (expert or learned policy), a seed, a duration."""

from __future__ import annotations

import json

import numpy as np

from bulletform.envs.factory import make_env  # noqa: F401  (re-exported: older imports)
from bulletform.impairments import event_times
from bulletform.lattice import lattice_patch
from bulletform.metrics import recovery_time, summarize
from bulletform.occupancy import landmarks_in_view
from bulletform.recording import EpisodeRecorder
from bulletform.tasks import task_class


def run_trial(
    task: str,
    controller,
    num_robots: int | None,
    seed: int,
    duration_s: float,
    record: bool = False,
    env_kwargs: dict | None = None,
    render_every: int = 0,
    handover_s: float = 0.0,
    start: str = "",
    rosbag: str | None = None,
) -> dict:
    """Run one episode. ``controller`` is ``"expert"`` or an object with ``act(obs) -> (N, 2)``.

    Returns the metrics of :func:`bulletform.metrics.summarize` plus ``seed``, ``num_robots``,
    ``final_error``, ``start_positions`` and ``final_positions`` (``(N, 2)`` m as nested lists, mm
    precision; mobile robots first, then landmarks), for tasks with landmarks ``landmark_in_view``
    (per landmark, the fraction of control steps at which it lies in some mobile robot's map
    square, :func:`~bulletform.occupancy.landmarks_in_view`) and ``landmark_in_view_at_start``
    (per landmark, whether it does so at t = 0) and, with ``record``, the :class:`~bulletform.recording.EpisodeRecord` under ``"record"``.
    ``handover_s > 0`` (a learned ``controller`` only): the expert drives until ``t = handover_s``
    s, then ``controller`` takes over from the expert's (converged) formation, a test of whether
    the policy *holds* a formation rather than reaches it; adds ``handover_error`` (E_g/d* at the
    hand-over) and ``handover_positions``.
    The triangulation teacher (expert trials, hand-overs) is eq. (7), ``expert="paper"``, unless
    ``env_kwargs`` name another (a policy trained on the lattice teacher records it).
    ``start = "lattice"`` (triangulation): the robots start on the N sites of a triangular lattice
    of spacing d* nearest to a site (:func:`~bulletform.lattice.lattice_patch`, every Gabriel edge
    at d*), headings drawn from the seed: a hold test with no expert.
    ``rosbag``: also write the episode as a rosbag2 folder there, replacing one that exists
    (:class:`~bulletform.wrappers.RecordRosbag`; the env then observes ``"both"``, same maps).
    ``render_every > 0`` also returns ``"frames"``: the env's ``rgb_array`` image every that many steps
    (``uint8 (F, 320, 320, 3)``); rendering only reads the simulation, so the metrics are unchanged.
    """
    expert = isinstance(controller, str) and controller == "expert"
    _check_trial(task, expert, duration_s, handover_s, start)
    env = _trial_env(task, num_robots, expert, env_kwargs, render_every, bool(rosbag))
    if rosbag:
        from bulletform.wrappers import RecordRosbag

        stepper = RecordRosbag(env, rosbag, overwrite=True)  # steps env, writes the bag
    else:
        stepper = env
    try:
        options = {"positions": lattice_patch(env.num_robots, env.d_star)} if start else {}
        obs, info = stepper.reset(seed=int(seed), options=options)
        if not expert and hasattr(controller, "reset"):
            controller.reset()  # a new episode (a policy forgets the features it kept)
        rec = _recorder(task, env, info) if record else None
        run = _Run(info)
        steps = int(round(duration_s / env.dt))
        lead_s = np.inf if expert else handover_s  # the expert leads until hand-over
        info, action = run.drive(stepper, controller, obs, info, steps, lead_s, rec, render_every)
        out = run.results(info, seed, env, steps)
        if rec is not None:
            rec.add(*_frame(info, np.zeros_like(action)))
            out["record"] = rec.finish()
        if render_every:
            out["frames"] = np.stack(run.frames)
        return out
    finally:
        stepper.close()


def _recorder(task: str, env, info: dict) -> EpisodeRecorder:
    """The trial's :class:`EpisodeRecorder`, naming the env's faults (if any) in the record."""
    faults = json.dumps(env.impairments.changed(), sort_keys=True) if env.impairments.active else ""
    return EpisodeRecorder(task, env.d_star, env.dt, info["landmark_mask"], faults)


def _check_trial(task: str, expert: bool, duration_s: float, handover_s: float, start: str):
    """``ValueError`` for a hand-over or a start that the trial cannot take."""
    if handover_s < 0 or (handover_s > 0 and expert):
        raise ValueError("handover_s must be >= 0 and needs a learned controller")
    if 0 < duration_s <= handover_s:
        raise ValueError(f"handover_s = {handover_s} s must be before the end ({duration_s} s)")
    if start not in ("", "lattice") or (start and task_class(task).team_size is not None):
        raise ValueError(f"start must be '' or 'lattice' (triangulation only), got {start!r}")


def _trial_env(task, num_robots, expert: bool, env_kwargs, render_every: int, points: bool = False):
    """The trial's env: the LIDAR off for the expert (on, with its returns, for ``points``); eq. (7)
    as the triangulation teacher unless ``env_kwargs`` name another (a policy records the teacher
    it learned from)."""
    kwargs = dict(env_kwargs or {})
    if len(task_class(task).teachers) > 1:
        kwargs.setdefault("expert", "paper")
    if render_every:
        kwargs.update(render_mode="rgb_array", render_size=320)
    return make_env(task, num_robots, observe="both" if points else not expert, **kwargs)


def _frame(info: dict, action) -> tuple:
    """One step of an episode record: time, poses, action, E_g/d*, Gabriel edges."""
    return (
        info["time"],
        info["positions"],
        info["headings"],
        action,
        info["formation_error"],
        info["edges"],
    )


class _Run:
    """What a trial keeps while it runs: E_g/d* over time, the start, landmarks in view, the
    hand-over, rendered frames."""

    def __init__(self, info: dict):
        self.times, self.errors = [info["time"]], [info["formation_error"]]
        self.start = info["positions"].copy()
        self.lm = np.asarray(info["landmark_mask"], dtype=bool)
        self.in_view = np.zeros(int(self.lm.sum()))
        self.in_view_at_start: np.ndarray | None = None
        self.handover: tuple | None = None
        self.frames: list = []

    def look(self, k: int, info: dict) -> None:
        """Count the landmarks some mobile robot's map square holds at step ``k``."""
        if self.lm.any():
            now = landmarks_in_view(info["positions"], info["headings"], self.lm)
            self.in_view += now
            if k == 0:
                self.in_view_at_start = now

    def drive(self, env, controller, obs, info, steps: int, lead_s: float, rec, render_every: int):
        """``steps`` control steps from ``obs``, ``info``: the expert's actions until ``t = lead_s`` s,
        then ``controller.act(obs)``'s; each step recorded into ``rec`` (if given) and every
        ``render_every``-th rendered. Returns the last info and the last action."""
        action = None
        for k in range(steps):
            self.look(k, info)
            if render_every and k % render_every == 0:
                self.frames.append(env.render())
            led = info["time"] < lead_s - 1e-9
            if not led and self.handover is None and lead_s > 0:
                self.handover = (info["formation_error"], info["positions"].copy())
            action = info["expert_action"] if led else controller.act(obs)
            if rec is not None:
                rec.add(*_frame(info, action))
            obs, _, _, _, info = env.step(action)
            self.times.append(info["time"])
            self.errors.append(info["formation_error"])
        return info, action

    def results(self, info: dict, seed: int, env, steps: int) -> dict:
        """:func:`summarize`'s metrics and the rest of :func:`run_trial`'s dict."""
        times, errors = np.array(self.times), np.array(self.errors)
        out = summarize(times, errors)
        out.update(
            seed=int(seed),
            num_robots=env.num_robots,
            final_error=float(errors[-1]),
            start_positions=np.round(self.start, 3).tolist(),
            final_positions=np.round(info["positions"], 3).tolist(),
        )
        events = event_times(env.impairments)  # robots stopped, removed or joined
        if events and events[-1] <= times[-1]:  # the team re-forms after the last of them
            out["recovery_s_10"] = recovery_time(times, errors, events[-1], 0.10)
        if self.handover is not None:
            out["handover_error"] = float(self.handover[0])
            out["handover_positions"] = np.round(self.handover[1], 3).tolist()
        if self.lm.any():
            out["landmark_in_view"] = np.round(self.in_view / max(steps, 1), 4).tolist()
            if self.in_view_at_start is not None:
                out["landmark_in_view_at_start"] = [bool(v) for v in self.in_view_at_start]
        return out
