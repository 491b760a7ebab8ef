"""The job of :class:`~sdqn_torchrl.envs.RMFSEnv`: pods handed out in order, legs advanced.

Every pod is served once, in the order drawn at reset; a task's legs are to the pod, to a
station and back (:mod:`sdqn_torchrl._phases`). :class:`TaskAssignment` is mixed into
``RMFSEnv`` and updates its state tensors out of place (``_task``, ``_phase``, ``_target``,
``_target_cell``, ``_next_task``, ``_loaded``, ``_pod_map``, ``_returned``).
"""

from __future__ import annotations

import torch

from sdqn_torchrl._phases import PHASE_IDLE, PHASE_RETURN, PHASE_TO_POD, PHASE_TO_STATION

__all__ = ["TaskAssignment"]


class TaskAssignment:
    """Task assignment (whole batch, reset rows) and leg ends of ``RMFSEnv``."""

    def _assign_tasks(self, need: torch.Tensor) -> None:
        """Give the next pods of the job to the agents in ``need`` ``[n, A]`` (vectorised)."""
        pods = self.layout.num_pods
        rank = need.cumsum(-1) - 1  # order among the needing agents of one env
        slot = self._next_task.unsqueeze(-1) + rank
        has_task = need & (slot < pods)
        pod = self._order.gather(-1, slot.clamp(max=pods - 1))
        self._task = torch.where(has_task, pod, self._task)
        self._phase = torch.where(
            has_task, PHASE_TO_POD, torch.where(need, PHASE_IDLE, self._phase)
        )
        # index_select: much cheaper than advanced indexing on CPU
        pod_cell = self.pod_cells.index_select(0, self._task.flatten()).view_as(self._target)
        self._target = torch.where(
            has_task.unsqueeze(-1),
            pod_cell,
            torch.where(need.unsqueeze(-1), self._pos, self._target),
        )
        self._next_task = self._next_task + need.sum(-1)
        self._next_task = self._next_task.clamp(max=pods)
        self._target_cell = self._padded_cell(self._target)

    def _assign_rows(self, rows: torch.Tensor) -> None:
        """:meth:`_assign_tasks` for whole envs ``rows`` just reset (job order drawn, counters 0).

        Same result as ``_assign_tasks(need)`` with ``need`` True on these rows, computed on the
        ``[k, A]`` rows only: a partial reset then costs O(k), not O(N).
        """
        k, a, pods = rows.numel(), self.num_agvs, self.layout.num_pods
        slot = torch.arange(a, device=self.device)  # rank among the agents; next_task is 0
        has_task = slot < pods
        pod = self._order.index_select(0, rows)[:, : min(a, pods)]
        if a > pods:  # more AGVs than pods: the extra ones keep their old task and idle
            pod = torch.cat([pod, self._task.index_select(0, rows)[:, pods:]], -1)
        phase = torch.where(has_task, PHASE_TO_POD, PHASE_IDLE).expand(k, a)
        pod_cell = self.pod_cells.index_select(0, pod.flatten()).view(k, a, 2)
        starts = self.start_cells.unsqueeze(0).expand(k, -1, -1)
        target = torch.where(has_task.unsqueeze(-1), pod_cell, starts)
        self._task = self._task.index_copy(0, rows, pod)
        self._phase = self._phase.index_copy(0, rows, phase)
        self._target = self._target.index_copy(0, rows, target)
        self._next_task = self._next_task.index_fill(0, rows, min(a, pods))
        self._target_cell = self._padded_cell(self._target)

    def _advance_tasks(self, goal: torch.Tensor) -> None:
        """Leg ends: lift / deliver / put down the pod of every agent in ``goal`` ``[n, A]``.

        Goals are rare (a few agents per step in a large batch), so the work is done on the
        list of agents that reached their target and written back with out-of-place
        ``index_copy``: no full-batch masked updates.
        """
        n, a = goal.shape
        if self.station_assignment == "random":
            # drawn every step for every agent, used or not: keeps the generator stream fixed
            station = torch.randint(
                self.layout.num_stations, (n, a), generator=self._generator, device=self.device
            )
        agent = goal.flatten().nonzero().squeeze(-1)  # flat agent ids
        if agent.numel() == 0:
            return
        env = agent // a
        phase = self._phase.flatten().index_select(0, agent)
        task = self._task.flatten().index_select(0, agent)
        pod_cell = self.pod_cells.index_select(0, task)  # [k, 2]
        lift = phase == PHASE_TO_POD  # leg 1 done: lift the pod, head to a station
        at_station = phase == PHASE_TO_STATION  # leg 2 done: bring it back
        drop = phase == PHASE_RETURN  # leg 3 done: put it down, count it, next task
        if self.station_assignment == "random":
            station = station.flatten().index_select(0, agent)
        else:
            station = self._nearest_station.index_select(0, task)
        # pod map: lifted pods leave their spot, returned ones are back
        height, width = self.layout.shape
        moved = lift | drop
        spot = (env * (height * width) + pod_cell[:, 0] * width + pod_cell[:, 1])[moved]
        self._pod_map = (
            self._pod_map.flatten().index_put((spot,), drop[moved]).view_as(self._pod_map)
        )
        self._returned = self._returned.index_add(0, env, drop.long())
        loaded = (self._loaded.flatten().index_select(0, agent) | lift) & ~drop
        self._loaded = self._loaded.flatten().index_copy(0, agent, loaded).view(n, a)
        target = self._target.view(-1, 2).index_select(0, agent)
        target = torch.where(
            lift.unsqueeze(-1),
            self.station_cells.index_select(0, station),
            torch.where(at_station.unsqueeze(-1), pod_cell, target),
        )
        self._target = self._target.view(-1, 2).index_copy(0, agent, target).view(n, a, 2)
        self._target_cell = self._padded_cell(self._target)
        phase = torch.where(lift, PHASE_TO_STATION, torch.where(at_station, PHASE_RETURN, phase))
        self._phase = self._phase.flatten().index_copy(0, agent, phase).view(n, a)
        # a read on CPU, and only on steps with a goal: cheaper than assigning for no one
        if bool(drop.any()):
            need = torch.zeros(n * a, dtype=torch.bool, device=self.device)
            self._assign_tasks(need.index_fill(0, agent[drop], True).view(n, a))
