"""bulletform: realistic-sensor multi-robot formation simulator and learned GNN formation control.

Importing registers ``bulletform/Formation-v0``, ``bulletform/LineFormation-v0`` and
``bulletform/CircleFormation-v0`` with Gymnasium, each with a native vector env (``gymnasium.make_vec(...,
vectorization_mode="vector_entry_point")``: K worlds in this process).
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

_ENVS = {  # id: (entry point, vector entry point: K worlds in one process)
    "bulletform/Formation-v0": ("formation:FormationEnv", "vector:formation_vector"),
    "bulletform/LineFormation-v0": ("line:LineFormationEnv", "vector:line_vector"),
    "bulletform/CircleFormation-v0": ("circle:CircleFormationEnv", "vector:circle_vector"),
}
for _id, (_entry, _vector) in _ENVS.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point=f"bulletform.envs.{_entry}",
            vector_entry_point=f"bulletform.envs.{_vector}",
            max_episode_steps=1200,
        )

ENV_IDS = {
    "triangulation": "bulletform/Formation-v0",
    "line": "bulletform/LineFormation-v0",
    "circle": "bulletform/CircleFormation-v0",
}


def load_policy(name_or_path, **kwargs):
    """Load a shipped policy (``"triangulation"``, ``"line"``, ``"circle"``) or a checkpoint path."""
    from bulletform.policy.checkpoint import load_policy as _load

    return _load(name_or_path, **kwargs)


def replay(bag, policy, **kwargs):
    """Run ``policy`` on a rosbag2 bag's recorded scans and ``/tf`` poses; the actions it would
    have sent beside the recorded ones (:func:`bulletform.evaluation.replay.replay`)."""
    from bulletform.evaluation.replay import replay as _replay

    return _replay(bag, policy, **kwargs)


__all__ = ["load_policy", "replay", "ENV_IDS", "__version__"]
