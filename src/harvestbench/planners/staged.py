"""Border-staged single-arm orders: the stages one after another, each exact by Held-Karp when
small, and the Held-Karp tables they and `relaxation` share (moved out of `relaxation`, which
re-exports `staged_sequence`)."""

from __future__ import annotations

import itertools

import numpy as np

from harvestbench.planners.instance import Instance

COST_SCALE = 10**9  # combined cost: ticks * COST_SCALE + distance in micrometres (both additive along a path)


def arm_costs(inst: Instance, arm: int, nodes: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Combined step costs: from the home to each node, and between nodes."""
    idx = np.asarray(nodes)
    start = inst.home_ticks[arm, idx] * COST_SCALE + np.round(inst.home_dist[arm, idx] * 1e6).astype(np.int64)
    pair = inst.fruit_ticks[np.ix_(idx, idx)] * COST_SCALE + np.round(inst.fruit_dist[np.ix_(idx, idx)] * 1e6).astype(
        np.int64
    )
    return start, pair


def hk_tables(c_start: np.ndarray, c_pair: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Held-Karp over subsets of the nodes with per-node start costs: (least cost, parent node)
    per (subset mask, last node)."""
    t = len(c_start)
    big = np.iinfo(np.int64).max // 4
    size = 1 << t
    dp = np.full((size, t), big, np.int64)
    parent = np.full((size, t), -1, np.int8 if t < 127 else np.int64)
    for s in range(t):
        dp[1 << s, s] = c_start[s]
    masks = np.arange(size)
    popcount = np.zeros(size, np.int64)
    for b in range(t):
        popcount += (masks >> b) & 1
    for p in range(2, t + 1):
        level = masks[popcount == p]
        for s in range(t):
            sel = level[(level >> s) & 1 == 1]
            if sel.size == 0:
                continue
            before = sel ^ (1 << s)
            cand = dp[before] + c_pair[:, s][None, :]
            q = np.argmin(cand, axis=1)
            dp[sel, s] = cand[np.arange(sel.size), q]
            parent[sel, s] = q
    return dp, parent


def hk_path(parent: np.ndarray, mask: int, last: int) -> list[int]:
    """The node order of the least-cost path over `mask` ending at `last`."""
    seq, cur = [], last
    while mask:
        seq.append(cur)
        nxt = int(parent[mask, cur])
        mask ^= 1 << cur
        cur = nxt
    return seq[::-1]


def _hk_chain_stage(c_start: np.ndarray, c_pair: np.ndarray) -> tuple[np.ndarray, list[list[int]]]:
    """Held-Karp over all nodes with per-node start costs: (cost per last node, path per last)."""
    t = len(c_start)
    dp, parent = hk_tables(c_start, c_pair)
    full = (1 << t) - 1
    paths = [hk_path(parent, full, last) for last in range(t)]
    return dp[full].copy(), paths


def staged_sequence(inst: Instance, arm: int, stages: list[list[int]], exact_max: int = 13) -> list[int]:
    """The fastest (then shortest) order that visits the stages one after another (every fruit of
    a stage before any of the next), each stage exact by Held-Karp up to `exact_max` fruit."""
    stages = [s for s in stages if s]
    if not stages:
        return []
    first = stages[0]
    c_start, _ = arm_costs(inst, arm, first)
    prev_nodes: list[int] = []
    prev_cost = np.zeros(0, np.int64)
    prev_paths: list[list[int]] = []
    for si, nodes in enumerate(stages):
        idx = np.asarray(nodes)
        if si == 0:
            start_cost = c_start
        else:
            pidx = np.asarray(prev_nodes)
            link = inst.fruit_ticks[np.ix_(pidx, idx)] * COST_SCALE + np.round(
                inst.fruit_dist[np.ix_(pidx, idx)] * 1e6
            ).astype(np.int64)
            tot = prev_cost[:, None] + link
            arg = np.argmin(tot, axis=0)
            start_cost = tot[arg, np.arange(len(nodes))]
        if len(nodes) > exact_max:
            # too many for Held-Karp: the cheapest entry, nearest neighbour, then 2-opt
            entry = int(np.argmin(start_cost))
            seq = [nodes[entry]]
            left = [f for f in nodes if f != nodes[entry]]
            while left:
                nxt = min(left, key=lambda f: (int(inst.fruit_ticks[seq[-1], f]), f))
                seq.append(nxt)
                left.remove(nxt)
            seq = _two_opt_stage(inst, seq)
            if si == 0:
                path = seq
            else:
                pidx = np.asarray(prev_nodes)
                link = inst.fruit_ticks[pidx, seq[0]] * COST_SCALE
                path = prev_paths[int(np.argmin(prev_cost + link))] + seq
            prev_nodes, prev_cost, prev_paths = [seq[-1]], np.array([_path_cost(inst, arm, path)], np.int64), [path]
            continue
        c_pair = inst.fruit_ticks[np.ix_(idx, idx)] * COST_SCALE + np.round(
            inst.fruit_dist[np.ix_(idx, idx)] * 1e6
        ).astype(np.int64)
        cost, paths = _hk_chain_stage(start_cost, c_pair)
        new_paths = []
        for _last, p in enumerate(paths):
            stage_seq = [nodes[q] for q in p]
            if si == 0:
                new_paths.append(stage_seq)
            else:
                pidx = np.asarray(prev_nodes)
                first_node = p[0]
                link = inst.fruit_ticks[pidx, nodes[first_node]] * COST_SCALE + np.round(
                    inst.fruit_dist[pidx, nodes[first_node]] * 1e6
                ).astype(np.int64)
                new_paths.append(prev_paths[int(np.argmin(prev_cost + link))] + stage_seq)
        prev_nodes, prev_cost, prev_paths = list(nodes), cost, new_paths
    return prev_paths[int(np.argmin(prev_cost))]


def _path_cost(inst: Instance, arm: int, seq: list[int]) -> int:
    return inst.arm_ticks(arm, seq) * COST_SCALE + round(inst.arm_distance(arm, seq) * 1e6)


def _two_opt_stage(inst: Instance, seq: list[int]) -> list[int]:
    """2-opt on a fixed first fruit (ticks, then distance)."""

    def cost(s: list[int]) -> tuple[int, float]:
        t = sum(int(inst.fruit_ticks[a, b]) for a, b in itertools.pairwise(s))
        d = sum(float(inst.fruit_dist[a, b]) for a, b in itertools.pairwise(s))
        return t, d

    best, best_c = seq, cost(seq)
    improved = True
    while improved:
        improved = False
        for i in range(1, len(best) - 1):
            for j in range(i + 1, len(best)):
                cand = best[:i] + best[i : j + 1][::-1] + best[j + 1 :]
                c = cost(cand)
                if c < best_c:
                    best, best_c, improved = cand, c, True
    return best
