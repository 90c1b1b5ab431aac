"""One closed-loop trial: an env, a controller (expert or learned policy), a seed, a duration."""

from __future__ import annotations

import json

import numpy as np

from bulletform.envs.factory import make_env  # noqa: F401  (re-exported: older imports)
from bulletform.impairments import event_times
from bulletform.metrics import recovery_time, summarize
from bulletform.occupancy import landmarks_in_view
from bulletform.recording import EpisodeRecorder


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
    ``render_every > 0`` also returns ``"frames"``: the env's ``rgb_array`` image every that many steps
    (``uint8 (F, 320, 320, 3)``); rendering only reads the simulation, so the metrics are unchanged.
    """
    expert = isinstance(controller, str) and controller == "expert"
    if handover_s < 0 or (handover_s > 0 and expert):
        raise ValueError("handover_s must be >= 0 and needs a learned controller")
    if 0 < duration_s <= handover_s:
        raise ValueError(f"handover_s = {handover_s} s must be before the end ({duration_s} s)")
    kwargs = dict(env_kwargs or {})
    if task == "triangulation":  # the reports' expert rows and hand-overs are eq. (7)'s unless
        kwargs.setdefault("expert", "paper")  # a policy records the teacher it learned from
    if render_every:
        kwargs.update(render_mode="rgb_array", render_size=320)
    env = make_env(task, num_robots, observe=not expert, **kwargs)
    try:
        obs, info = env.reset(seed=int(seed))
        from bulletform.policy.checkpoint import Policy

        talks = isinstance(controller, Policy)  # a learned policy exchanges GNN messages
        if talks:  # a new episode: it keeps features for stale messages
            controller.reset(env.impairments.message_max_age_steps)
        elif not expert and hasattr(controller, "reset"):
            controller.reset()
        steps = int(round(duration_s / env.dt))
        times, errors = [info["time"]], [info["formation_error"]]
        start = info["positions"].copy()
        faults = (
            json.dumps(env.impairments.changed(), sort_keys=True) if env.impairments.active else ""
        )
        rec = (
            EpisodeRecorder(task, env.d_star, env.dt, info["landmark_mask"], faults)
            if record
            else None
        )
        frames = []
        lm = np.asarray(info["landmark_mask"], dtype=bool)
        in_view = np.zeros(int(lm.sum()))
        in_view_at_start = None
        handover = None
        for k in range(steps):
            if lm.any():
                now = landmarks_in_view(info["positions"], info["headings"], lm)
                in_view += now
                if k == 0:
                    in_view_at_start = now
            if render_every and k % render_every == 0:
                frames.append(env.render())
            led = expert or info["time"] < handover_s - 1e-9  # the expert leads until hand-over
            if not led and handover is None and handover_s > 0:
                handover = (info["formation_error"], info["positions"].copy())
            if led:
                action = info["expert_action"]
            elif talks and "message_age" in info:  # impaired links: the messages robots hold
                action = controller.act(obs, message_age=info["message_age"])
            else:
                action = controller.act(obs)
            if rec is not None:
                rec.add(
                    info["time"],
                    info["positions"],
                    info["headings"],
                    action,
                    info["formation_error"],
                    info["edges"],
                )
            obs, _, _, _, info = env.step(action)
            times.append(info["time"])
            errors.append(info["formation_error"])
        if rec is not None:
            rec.add(
                info["time"],
                info["positions"],
                info["headings"],
                np.zeros_like(action),
                info["formation_error"],
                info["edges"],
            )
        out = summarize(np.array(times), np.array(errors))
        out.update(
            seed=int(seed),
            num_robots=env.num_robots,
            final_error=float(errors[-1]),
            start_positions=np.round(start, 3).tolist(),
            final_positions=np.round(info["positions"], 3).tolist(),
        )
        events = event_times(env.impairments)  # robots stopped, removed or joined
        if events and events[-1] <= times[-1]:  # the team re-forms after the last of them
            out["recovery_s_10"] = recovery_time(
                np.array(times), np.array(errors), events[-1], 0.10
            )
        if handover is not None:
            out["handover_error"] = float(handover[0])
            out["handover_positions"] = np.round(handover[1], 3).tolist()
        if lm.any():
            out["landmark_in_view"] = np.round(in_view / max(steps, 1), 4).tolist()
            if in_view_at_start is not None:
                out["landmark_in_view_at_start"] = [bool(v) for v in in_view_at_start]
        if rec is not None:
            out["record"] = rec.finish()
        if render_every:
            out["frames"] = np.stack(frames)
        return out
    finally:
        env.close()
