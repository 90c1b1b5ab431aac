"""The array types an env hands out: ``info["edges"]`` (:class:`EdgeList`) and
``obs["occupancy"]`` (:class:`OccupancyMaps`, maps that carry the settings that shaped them)."""

from __future__ import annotations

import numpy as np


class EdgeList:
    """``info["edges"]``: the Gabriel edges ``(E, 2)`` int (each once, ``i < j``) as an object
    that reads like that array (indexing, ``len``, iteration, ``np.asarray``, ``.shape``,
    ``.astype`` ...; ``==`` compares the whole list) but is not an ``np.ndarray``: Gymnasium's vector envs stack every ndarray
    entry of ``info`` into one array, which fails when E differs between envs, and keep any other
    object as it is (an object array of these). ``.array`` is the plain array."""

    __slots__ = ("array",)

    def __init__(self, edges: np.ndarray):
        self.array = np.asarray(edges)

    def __array__(self, dtype=None, copy=None):
        a = self.array if dtype is None else self.array.astype(dtype)
        return a.copy() if copy else a

    def __getitem__(self, key):
        return self.array[key]

    def __len__(self) -> int:
        return len(self.array)

    def __iter__(self):
        return iter(self.array)

    def __eq__(self, other) -> bool:  # one bool (the same edges), as Gymnasium's checker expects
        return bool(np.array_equal(self.array, np.asarray(other)))

    __hash__ = None  # type: ignore[assignment]  # unhashable, as an ndarray is

    def __getattr__(self, name):  # shape, dtype, astype, tolist, T, copy ...
        if name == "array":
            raise AttributeError(name)
        return getattr(self.array, name)

    def __getstate__(self):
        return self.array

    def __setstate__(self, state):
        self.array = state

    def __repr__(self) -> str:
        return f"EdgeList({self.array.tolist()})"


class OccupancyMaps(np.ndarray):
    """``obs["occupancy"]``: the ``uint8 (N, 100, 100)`` maps, carrying ``settings``: the env
    keywords that shaped them (``task``, ``map_frame``, ``landmark_body``), so that a policy
    trained on other maps refuses them (:meth:`~bulletform.policy.runtime.Policy.act`)
    instead of acting on them silently. Slices and views keep ``settings``; copies made by
    ``np.array`` or ``np.asarray(..., dtype)`` and stacks (a vector env's batch) are plain
    arrays without them."""

    def __new__(cls, maps: np.ndarray, settings: dict):
        obj = np.asarray(maps).view(cls)
        obj.settings = settings
        return obj

    def __array_finalize__(self, obj):
        self.settings = getattr(obj, "settings", None)

    def __reduce__(self):  # pickled (an async vector env's pipe) as the plain array
        return np.asarray(self).__reduce__()
