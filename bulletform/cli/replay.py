"""``bulletform replay BAG --policy NAME``: a policy on a bag's recorded point clouds and /tf poses."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

EXAMPLES = """examples:
  python -m bulletform replay /tmp/rec/records/oneoff_triangulation_learned_N5_s1000-rosbag/episode_0000 --policy triangulation
  python -m bulletform replay BAG --policy triangulation --points-topic '/robot_{i}/velodyne_points' --out actions.npz
"""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m bulletform replay",
        description="Rebuild each robot's occupancy map from a rosbag2 bag's point clouds with the "
        "env's binning, take the Gabriel graph of its /tf poses, and run a policy on every step; "
        "write the actions it would have sent beside the recorded commands (an .npz with "
        "times_s, actions, recorded) and print how far apart they are (docs/recording.md).",
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("bag", type=Path, help="a rosbag2 folder (or any bag rosbags reads)")
    ap.add_argument(
        "--policy", required=True, help="a shipped policy name (triangulation, ...) or a .pt path"
    )
    ap.add_argument(
        "--points-topic",
        default="/robot_{i}/points",
        help="robot i's PointCloud2 topic, {i} its index (default: %(default)s)",
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="the .npz to write (default: BAG-replay.npz beside the bag folder)",
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from bulletform.evaluation.replay import replay

    out = args.out or args.bag.parent / f"{args.bag.name}-replay.npz"
    try:
        result = replay(args.bag, args.policy, points_topic=args.points_topic)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    result.save(out)
    print("\n".join(result.summary()))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
