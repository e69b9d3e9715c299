"""Rebuild tests/data/golden_subset.npz from the full golden recordings in shared/reference/golden/.

    python tests/data/make_golden_subset.py [path/to/golden_env.npz]

The subset is a fixed, documented choice of rows (no randomness), so re-running this script reproduces the file.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DEFAULT_SOURCE = HERE.parents[2] / "shared" / "reference" / "golden" / "golden_env.npz"


def select_rows(golden: dict[str, np.ndarray]) -> np.ndarray:
    """Rows chosen to cover every behaviour: tool contacts, stick grasps, hand grasps, plain movements."""
    tool = np.flatnonzero(golden["block_moved_by_tool"])
    hand = np.flatnonzero(golden["block_moved_by_hand"])
    moved = golden["block_moved_by_tool"] | golden["block_moved_by_hand"]
    stick_only = np.flatnonzero(golden["stick_grasped"] & ~moved)
    plain = np.flatnonzero(~golden["stick_grasped"] & ~golden["block_moved_by_hand"])
    chosen = np.concatenate([tool[::9], hand[::12], stick_only[::60], plain[::120]])
    # Add the other fixed toy positions of the chosen real-run commands: same trajectories, new contexts.
    shared_m = np.isin(golden["row_m_index"], golden["row_m_index"][chosen]) & (golden["row_source"] == 4)
    return np.unique(np.concatenate([chosen, np.flatnonzero(shared_m)[::4]]))


def main(source: Path) -> None:
    golden = dict(np.load(source, allow_pickle=False))
    rows = select_rows(golden)
    unique_m, row_m = np.unique(golden["row_m_index"][rows], return_inverse=True)
    m_index = unique_m  # per-motor arrays are stored once per motor vector; row_m points into them
    subset = {
        "rows": rows,
        "row_m": row_m,
        "m": golden["m"][m_index],
        "block_pos": golden["row_block_pos"][rows],
        "source": golden["row_source"][rows],
        "joint_traj_dmp": golden["joint_traj_dmp"][m_index],
        "hand_traj": golden["hand_traj"][m_index],
        "stick_end_traj": golden["stick_end_traj"][m_index],
        "stick_held_traj": golden["stick_held_traj"][m_index],
        "block_traj": golden["block_traj"][rows],
        "block_move_traj": golden["block_move_traj"][rows],
        "s": golden["s"][rows],
        "stick_grasped": golden["stick_grasped"][rows],
        "block_moved_by_hand": golden["block_moved_by_hand"][rows],
        "block_moved_by_tool": golden["block_moved_by_tool"][rows],
        "code_tool_moved": golden["code_tool_moved"][rows],
        "code_tool_touched_obj": golden["code_tool_touched_obj"][rows],
        "code_obj_moved_with_hand": golden["code_obj_moved_with_hand"][rows],
        "dmp_params": golden["dmp_params"],
        "dmp_traj": golden["dmp_traj"],
        "dmp_traj_frontterm_variant": golden["dmp_traj_frontterm_variant"],
    }
    target = HERE / "golden_subset.npz"
    np.savez_compressed(target, **subset)
    print(f"wrote {target}: {len(rows)} rows, {target.stat().st_size / 1024:.0f} KiB")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_SOURCE)
