"""Can the paper's CNN read eq. (7)'s command off one map as precisely as the map holds it?

Issue 54 asks where the learned error comes from. This measures the perception half alone,
without DAgger, the GNN or a closed loop: near-formed teams (an exact triangulation of N = 5 or
9 robots, 2 m edges, rotated at random, every robot moved by Gaussian noise of σ = 2, 5, 10 or
20 cm, headings uniform), one map per robot, and as the target each robot's own eq. (7) term in
its body frame, v_i = Σ_j (d_ij − d*) / d_ij · (p_j − p_i) over its Gabriel neighbours (K_c = 1,
m), from the true positions after the env's reset. Read back by

- ``modular``: the modular baseline's detections in the same map (``modular.detect_robots``,
  its local Gabriel graph, the same sum; no learning);
- ``cnn``: Table 1's encoder and a linear layer 128 → 2, trained on the maps from scratch;
- ``cnn-warm``: the same, its encoder starting from a shipped network's;
- ``cnn-warm-coord``: as ``cnn-warm`` with two coordinate channels (x, y in m, the map's body
  frame) added to the input, their first-layer weights starting at zero.

Trained on 80 % of the starts, scored on the other 20 % (RMS error of v, cm, per σ, beside the
RMS of v itself). Torch on one thread.

    python experiments/tri-perception/run.py --starts 1500 --epochs 6 --out experiments/tri-perception
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

import bulletform
from bulletform.constants import D_STAR_M
from bulletform.experts import distance_gradient_law
from bulletform.graph import gabriel_edges
from bulletform.lattice import lattice_patch, rotation
from bulletform.modular import cell_centres, detect_robots, local_graph
from bulletform.occupancy import MAP_SIZE, world_to_body
from bulletform.policy.cnn import OccupancyEncoder

SIGMAS_M = (0.02, 0.05, 0.1, 0.2)


def eq7_terms(positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
    """Each robot's eq. (7) term with K_c = 1 over the true Gabriel graph, body frame, m."""
    v = distance_gradient_law(positions, gabriel_edges(positions), D_STAR_M, 1.0)
    return world_to_body(v[:, None], np.zeros_like(v), headings)[:, 0]  # a vector: no shift


def modular_terms(occupancy: np.ndarray) -> np.ndarray:
    """The same term from the modular baseline's detections in each robot's own map."""
    out = np.zeros((len(occupancy), 2))
    for i, m in enumerate(occupancy):
        pts, own, _ = local_graph(detect_robots(m), D_STAR_M)
        if len(own):
            out[i] = distance_gradient_law(pts, own, D_STAR_M, 1.0)[0]
    return out


def scenes(starts: int, seed: int):
    """Maps ``(M, 100, 100)`` uint8, targets, modular read-backs, σ and start index per map."""
    rng = np.random.default_rng(seed)
    envs = {n: gym.make("bulletform/Formation-v0", num_robots=n) for n in (5, 9)}
    maps, target, modular, sigma, start = [], [], [], [], []
    for s in range(starts):
        n = (5, 9)[s % 2]
        sd = SIGMAS_M[(s // 2) % len(SIGMAS_M)]
        for _ in range(100):  # redraw a start whose robots would overlap
            p = lattice_patch(n, D_STAR_M) @ rotation(rng.uniform(0, 2 * np.pi)).T
            p = p + rng.normal(0.0, sd, p.shape)
            if np.min(np.linalg.norm(p[:, None] - p[None], axis=2) + 9 * np.eye(n)) > 0.6:
                break
        obs, info = envs[n].reset(
            seed=seed + s, options={"positions": p, "headings": rng.uniform(-np.pi, np.pi, n)}
        )
        maps.append(obs["occupancy"])
        target.append(eq7_terms(info["positions"], info["headings"]))
        modular.append(modular_terms(obs["occupancy"]))
        sigma += [sd] * n
        start += [s] * n
    for env in envs.values():
        env.close()
    return (
        np.concatenate(maps),
        np.concatenate(target),
        np.concatenate(modular),
        np.array(sigma),
        np.array(start),
    )


class Reader(nn.Module):
    """Table 1's encoder (optionally with coordinate channels) and a linear read-out to v (m)."""

    def __init__(self, coord: bool = False):
        super().__init__()
        self.encoder = OccupancyEncoder(128)
        self.coord = coord
        if coord:  # two more input channels, starting at zero: the warm encoder's function
            old = self.encoder.blocks[0][0]
            new = nn.Conv2d(3, old.out_channels, 3, 1, 1, bias=False)
            with torch.no_grad():
                new.weight.zero_()
                new.weight[:, :1] = old.weight
            self.encoder.blocks[0][0] = new
            ii, jj = np.meshgrid(np.arange(MAP_SIZE), np.arange(MAP_SIZE), indexing="ij")
            xy = cell_centres(
                ii.ravel(), jj.ravel()
            )  # (100 * 100, 2), cell [i, j] at row 100 i + j
            grid = torch.tensor(xy.reshape(MAP_SIZE, MAP_SIZE, 2), dtype=torch.float32)
            self.register_buffer("grid", grid.permute(2, 0, 1).unsqueeze(0))
        self.out = nn.Linear(128, 2)

    def load_encoder(self, state: dict) -> None:
        if self.coord:
            w = state["blocks.0.0.weight"]
            state = dict(
                state,
                **{"blocks.0.0.weight": torch.cat([w, torch.zeros_like(w).repeat(1, 2, 1, 1)], 1)},
            )
        self.encoder.load_state_dict(state)

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        x = maps.float().unsqueeze(1)
        if self.coord:
            x = torch.cat([x, self.grid.expand(len(x), -1, -1, -1)], 1)
        return self.out(self.encoder(x))


def train(
    model: Reader, maps, target, epochs: int, batch: int, lr: float, seed: int
) -> list[float]:
    """Adam on the MSE of v (in units of 10 cm, so the small targets are not lost in rounding)."""
    torch.manual_seed(seed)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    x, y = torch.from_numpy(maps), torch.from_numpy(target / 0.1).float()
    losses = []
    for _ in range(epochs):
        model.train()
        order, total = torch.randperm(len(x)), 0.0
        for k in range(0, len(x), batch):
            idx = order[k : k + batch]
            loss = nn.functional.mse_loss(model(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        losses.append(total / len(x))
    return losses


@torch.no_grad()
def predict(model: Reader, maps) -> np.ndarray:
    model.eval()
    x = torch.from_numpy(maps)
    return np.concatenate([model(x[k : k + 256]).numpy() for k in range(0, len(x), 256)]) * 0.1


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(a * a, axis=1))))


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--starts", type=int, default=1500, help="teams (half N = 5, half N = 9)")
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument(
        "--policy", default="triangulation", help="shipped name or path: the warm encoders' start"
    )
    ap.add_argument("--seed", type=int, default=7000)
    ap.add_argument("--models", default="cnn,cnn-warm,cnn-warm-coord")
    ap.add_argument("--out", type=Path, default=Path("experiments/tri-perception"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    maps, target, modular, sigma, start = scenes(args.starts, args.seed)
    test = start % 5 == 4
    print(
        f"{len(maps)} maps from {args.starts} starts in {time.perf_counter() - t0:.0f} s",
        flush=True,
    )
    warm = bulletform.load_policy(args.policy).model.encoder.state_dict()
    preds, curves, times = {"modular": modular[test]}, {}, {}
    for name in [m for m in args.models.split(",") if m]:
        t = time.perf_counter()
        model = Reader(coord=name.endswith("coord"))
        if "warm" in name:
            model.load_encoder(warm)
        curves[name] = train(
            model, maps[~test], target[~test], args.epochs, args.batch, args.lr, args.seed
        )
        preds[name] = predict(model, maps[test])
        times[name] = time.perf_counter() - t
        print(
            f"{name}: {times[name]:.0f} s, train MSE by epoch {np.round(curves[name], 4).tolist()}",
            flush=True,
        )
    rows = []
    for sd in SIGMAS_M:
        sel = sigma[test] == sd
        row = {
            "sigma_cm": 100 * sd,
            "maps": int(sel.sum()),
            "rms_v_cm": 100 * rms(target[test][sel]),
        }
        row.update(
            {f"rmse_{k}_cm": 100 * rms(v[sel] - target[test][sel]) for k, v in preds.items()}
        )
        rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    result = {
        "args": {k: str(v) for k, v in vars(args).items()},
        "rows": rows,
        "train_mse": curves,
        "train_s": times,
        "maps": int(len(maps)),
        "test_maps": int(test.sum()),
    }
    (args.out / "results.json").write_text(json.dumps(result, indent=1))
    cols = ["rms_v_cm"] + [f"rmse_{k}_cm" for k in preds]
    lines = [
        "| σ cm | test maps | "
        + " | ".join(c[:-3].replace("rmse_", "error ") for c in cols)
        + " |",
        "|---|---|" + "---|" * len(cols),
    ]
    lines += [
        f"| {r['sigma_cm']:.0f} | {r['maps']} | " + " | ".join(f"{r[c]:.2f}" for c in cols) + " |"
        for r in rows
    ]
    (args.out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
