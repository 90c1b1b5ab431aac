"""bulletform: realistic-sensor multi-robot formation simulator and learned GNN formation control.

Importing registers ``bulletform/Formation-v0``, ``bulletform/LineFormation-v0`` and
``bulletform/CircleFormation-v0`` with Gymnasium.
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

_ENVS = {
    "bulletform/Formation-v0": "bulletform.envs.formation:FormationEnv",
    "bulletform/LineFormation-v0": "bulletform.envs.line:LineFormationEnv",
    "bulletform/CircleFormation-v0": "bulletform.envs.circle:CircleFormationEnv",
}
for _id, _entry in _ENVS.items():
    if _id not in registry:
        register(id=_id, entry_point=_entry, max_episode_steps=1200)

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
