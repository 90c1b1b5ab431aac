"""Compact episode records (``.npz``) that evaluation and plotting read back."""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
_KEYS = (
    "version",
    "task",
    "d_star",
    "dt",
    "times",
    "positions",
    "headings",
    "actions",
    "errors",
    "landmark_mask",
    "edges",
    "edge_offsets",
)


@dataclass
class EpisodeRecord:
    """One episode: ``T`` steps of ``N`` robots. Edges of step k are ``edges[edge_offsets[k]:edge_offsets[k+1]]``."""

    task: str
    d_star: float
    dt: float
    times: np.ndarray  # (T,) s
    positions: np.ndarray  # (T, N, 2) m
    headings: np.ndarray  # (T, N) rad
    actions: np.ndarray  # (T, N, 2) normalised wheel speeds applied after this state
    errors: np.ndarray  # (T,) formation_error
    landmark_mask: np.ndarray  # (N,) bool
    edges: np.ndarray  # (sum E_k, 2) Gabriel edges, concatenated over steps
    edge_offsets: np.ndarray  # (T + 1,)
    impairments: str = ""  # JSON of the env's impairments (their non-default fields); "" = none

    def edges_at(self, k: int) -> np.ndarray:
        return self.edges[self.edge_offsets[k] : self.edge_offsets[k + 1]]

    def save(self, path: str | Path) -> None:
        np.savez_compressed(
            path,
            version=FORMAT_VERSION,
            task=self.task,
            d_star=self.d_star,
            dt=self.dt,
            times=self.times,
            positions=self.positions.astype(np.float32),
            headings=self.headings.astype(np.float32),
            actions=self.actions.astype(np.float32),
            errors=self.errors,
            landmark_mask=self.landmark_mask,
            edges=self.edges.astype(np.int16 if self.positions.shape[1] < 32000 else np.int32),
            edge_offsets=self.edge_offsets,
            impairments=self.impairments,
        )

    @classmethod
    def load(cls, path: str | Path) -> EpisodeRecord:
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = [k for k in _KEYS if k not in z.files]
                if missing:
                    raise ValueError(f"{path}: not an episode record (missing {missing})")
                if int(z["version"]) != FORMAT_VERSION:
                    raise ValueError(
                        f"{path}: episode record version {int(z['version'])}, expected {FORMAT_VERSION}"
                    )
                data = {k: z[k] for k in _KEYS if k != "version"}
                # optional: records from before impairments existed have none
                data["impairments"] = str(z["impairments"]) if "impairments" in z.files else ""
        except (zipfile.BadZipFile, EOFError, OSError) as exc:
            raise ValueError(f"{path}: truncated or unreadable episode record ({exc})") from exc
        data["task"] = str(data["task"])
        data["d_star"] = float(data["d_star"])
        data["dt"] = float(data["dt"])
        data["edges"] = data["edges"].astype(np.int64)
        return cls(**data)


class EpisodeRecorder:
    """Accumulates steps; ``finish()`` returns an :class:`EpisodeRecord`."""

    def __init__(
        self, task: str, d_star: float, dt: float, landmark_mask: np.ndarray, impairments: str = ""
    ):
        self.meta = (task, d_star, dt, np.asarray(landmark_mask, dtype=bool))
        self.impairments = impairments
        self.rows: list[tuple] = []

    def add(self, time: float, positions, headings, action, error: float, edges) -> None:
        self.rows.append(
            (
                time,
                np.array(positions),
                np.array(headings),
                np.array(action),
                error,
                np.array(edges),
            )
        )

    def finish(self) -> EpisodeRecord:
        task, d_star, dt, mask = self.meta
        t, p, h, a, e, edges = zip(*self.rows, strict=True)
        offsets = np.concatenate([[0], np.cumsum([len(x) for x in edges])])
        return EpisodeRecord(
            task,
            d_star,
            dt,
            np.array(t),
            np.stack(p),
            np.stack(h),
            np.stack(a),
            np.array(e, dtype=float),
            mask,
            np.concatenate(edges).reshape(-1, 2),
            offsets,
            self.impairments,
        )
