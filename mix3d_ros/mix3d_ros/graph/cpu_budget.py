"""How many CPU threads each process of a profile may use (ROS-free).

torch sizes its thread pool to the machine, so on 2 cores each of the three split stages ran 2
threads: 6 busy threads fought the sim and the camera for 2 cores, chunks arrived 1.4-4 s old
and sim_node dropped every one as stale. The graph is a pipeline: every stage should have about
its share of the cores, not all of them. The budget gives the torch stages the cores left after
one for the robot side (sim rendering, camera preprocessing; none is reserved when the machine
has no more cores than stages), split evenly, at least 1 each. A `threads` parameter set in the
profile (or with --set) wins; `cores` in the profile, or `mix3d up --cores`, replaces the count
of this machine's usable cores.
"""
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

# executables whose `threads` parameter sizes a torch pool
TORCH_EXECUTABLES = frozenset({"geometry_node", "encoder_node", "action_node", "policy_node"})
# processes that do real work besides torch (they get the reserved core)
ROBOT_SIDE = frozenset({"sim_node", "camera_node"})
THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def usable_cores() -> int:
    """Cores this process may run on (CPU affinity / cpuset aware)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def thread_budget(processes: Sequence[tuple[str, str, Mapping[str, Any]]],
                  cores: int | None = None) -> dict[str, int]:
    """{process name: threads} for (name, executable, params) triples; explicit `threads` > 0 win.

    Only torch stages get an entry; explicit settings count against the cores they take.
    """
    cores = usable_cores() if cores is None else int(cores)
    if cores < 1:
        raise ValueError(f"cores must be >= 1, got {cores}")
    torch_procs = [(n, p) for n, exe, p in processes if exe in TORCH_EXECUTABLES]
    explicit = {n: int(p["threads"]) for n, p in torch_procs if int(p.get("threads", 0) or 0) > 0}
    auto = [n for n, _ in torch_procs if n not in explicit]
    reserve = 1 if any(exe in ROBOT_SIDE for _, exe, _ in processes) and cores > len(torch_procs) else 0
    free = cores - reserve - sum(explicit.values())
    share = max(1, free // len(auto)) if auto else 0
    return {n: explicit.get(n, share) for n, _ in torch_procs}


def thread_env(threads: int) -> dict[str, str]:
    """Environment that caps OpenMP / BLAS pools (torch reads it at import, before set_num_threads)."""
    return {k: str(threads) for k in THREAD_ENV}


def describe(budget: Mapping[str, int], cores: int) -> str:
    parts = ", ".join(f"{n} {t} thread{'s' if t != 1 else ''}" for n, t in budget.items())
    return f"CPU budget: {cores} cores; {parts or 'no torch stages'}"
