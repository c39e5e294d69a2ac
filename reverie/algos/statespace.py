"""Action-based state construction: merge the sensations that call for the same action.

Asada et al. (1995a) build the state space from the action side: sensation vectors whose best
action command is the same fall into one state, even when they look different. Here the
sensations are the cells of a fine discrete grid (the bins of the blob features), each with the
greedy action of a table learned on that grid, and a state is a connected region of cells with
one greedy action: neighbouring cells (one bin apart on one axis) with the same action merge.
Cells off the grid (such as "ball lost") have no neighbours; those with the same action merge.
Cells the learner never visited carry no evidence and join a neighbouring region.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

__all__ = ["StatePartition", "action_based_states", "construct_states"]


@dataclass
class StatePartition:
    """A partition of the fine cells into states.

    Attributes:
        mapping: the state of each cell (``num_cells`` ints in ``[0, num_states)``).
        num_states: the number of states.
        actions: the greedy action of each state.
    """

    mapping: torch.Tensor
    num_states: int
    actions: torch.Tensor


class _UnionFind:
    def __init__(self, n: int):
        self.parent = list(range(n))

    def find(self, i: int) -> int:
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def union(self, i: int, j: int) -> None:
        ri, rj = self.find(i), self.find(j)
        if ri != rj:
            self.parent[max(ri, rj)] = min(ri, rj)


def _neighbours(cell: int, shape: Sequence[int]):
    coords, rest = [], cell
    for size in reversed(shape):
        coords.append(rest % size)
        rest //= size
    coords = coords[::-1]
    stride = 1
    strides = []
    for size in reversed(shape):
        strides.append(stride)
        stride *= size
    strides = strides[::-1]
    for axis, size in enumerate(shape):
        for delta in (-1, 1):
            c = coords[axis] + delta
            if 0 <= c < size:
                yield cell + delta * strides[axis]


def action_based_states(
    greedy: torch.Tensor,
    grid_shape: Sequence[int],
    *,
    visited: torch.Tensor | None = None,
    connected: bool = True,
) -> StatePartition:
    """Merge the cells that call for the same greedy action into states.

    Args:
        greedy: the greedy action of each cell (``num_cells`` action indices). The first
            ``prod(grid_shape)`` cells form a row-major grid; any further cells are off-grid.
        grid_shape: the number of bins on each axis of the grid.
        visited: bool per cell, ``False`` where the learner has no evidence; default all.
        connected: merge only neighbouring grid cells (regions); ``False`` merges every cell
            with the same action into one state.

    Returns:
        The :class:`StatePartition`, states numbered in the order of their first cell.

    Example:
        >>> greedy = torch.tensor([0, 0, 1, 1, 0, 2])  # a 1-D grid of 5 cells, one off-grid
        >>> p = action_based_states(greedy, [5])
        >>> p.mapping.tolist(), p.num_states
        ([0, 0, 1, 1, 2, 3], 4)
    """
    greedy = greedy.long().reshape(-1)
    n, grid = greedy.numel(), math.prod(grid_shape)
    if grid > n:
        raise ValueError(f"grid_shape {tuple(grid_shape)} has more cells than greedy ({n}).")
    visited = torch.ones(n, dtype=torch.bool) if visited is None else visited.bool().reshape(-1)
    act, seen = greedy.tolist(), visited.tolist()
    sets = _UnionFind(n)
    if connected:
        for cell in range(grid):
            if not seen[cell]:
                continue
            for other in _neighbours(cell, grid_shape):
                if seen[other] and act[other] == act[cell]:
                    sets.union(cell, other)
    else:
        first: dict[int, int] = {}
        for cell in range(grid):
            if seen[cell]:
                sets.union(cell, first.setdefault(act[cell], cell))
    off_grid: dict[int, int] = {}
    for cell in range(grid, n):
        if seen[cell]:
            sets.union(cell, off_grid.setdefault(act[cell], cell))
    # Unvisited grid cells join a visited neighbour, spreading outwards; isolated ones stay alone.
    pending = [c for c in range(grid) if not seen[c]]
    known = set(c for c in range(grid) if seen[c])
    while pending:
        still = []
        for cell in pending:
            near = [o for o in _neighbours(cell, grid_shape) if o in known]
            if near:
                sets.union(cell, min(near, key=sets.find))
            else:
                still.append(cell)
        grown = set(pending) - set(still)
        if not grown:
            break
        known |= grown
        pending = still
    roots = [sets.find(c) for c in range(n)]
    number: dict[int, int] = {}
    mapping = torch.tensor([number.setdefault(r, len(number)) for r in roots], dtype=torch.long)
    actions = torch.zeros(len(number), dtype=torch.long)
    for cell in range(n):
        if seen[cell]:
            actions[mapping[cell]] = act[cell]
    return StatePartition(mapping=mapping, num_states=len(number), actions=actions)


def construct_states(
    table: torch.Tensor, visits: torch.Tensor, grid_shape: Sequence[int]
) -> tuple[StatePartition, torch.Tensor]:
    """Build action-based states from a table learned on the fine cells, and their first values.

    A cell counts as evidence only when it was visited and some value is no longer zero: a
    cell whose values are all still zero was never followed by a reward, and its ``argmax``
    (the first action) says nothing, so it joins a neighbouring region rather than pulling
    all such cells into one state of the first action. The merged states start from the
    cells' values, averaged with their visits as weights, so the second stage goes on from
    what the first learned.

    Args:
        table: ``(num_cells, num_actions)`` values learned on the cells.
        visits: visits of each cell.
        grid_shape: the number of bins on each axis of the grid.

    Returns:
        The :class:`StatePartition` and the ``(num_states, num_actions)`` first values.

    Example:
        >>> table = torch.tensor([[1.0, 0.0], [2.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
        >>> p, init = construct_states(table, torch.tensor([1, 3, 5, 1]), [4])
        >>> p.mapping.tolist(), init[0].tolist()
        ([0, 0, 0, 1], [1.75, 0.0])
    """
    table, visits = table.detach().float(), visits.float().reshape(-1)
    evidence = (visits > 0) & (table != 0).any(-1)
    cells = action_based_states(table.argmax(-1), grid_shape, visited=evidence)
    weight = torch.where(evidence, visits, 0.0)
    total = torch.zeros(cells.num_states).index_add_(0, cells.mapping, weight)
    summed = torch.zeros(cells.num_states, table.shape[-1])
    summed.index_add_(0, cells.mapping, table * weight[:, None])
    return cells, summed / total.clamp_min(1e-12)[:, None]
