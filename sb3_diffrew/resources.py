"""How a run uses the machine, in one object: never what it learns.

The same command gives the same run with any of these settings except ``update_threads``,
whose count changes QMIX's float rounding; its default is therefore a fixed 2, not the
machine's core count, and a sweep records the count it gives each cell.
"""

from __future__ import annotations

from dataclasses import dataclass

MAX_THREADS = 256  # torch segfaulted at 100000 intra-op threads


@dataclass(frozen=True)
class Resources:
    num_threads: int = 1
    """Torch intra-op threads of the learner (1 measured fastest on 2 cores: more fight the
    env workers)."""
    update_threads: int | None = None
    """Torch threads during the updates of an algorithm that has them (QMIX's, which the env
    copies wait out); None: num_threads."""
    env_in_learner: bool = True
    """Env copy 0 steps in the learner process while workers step the others (faster on few
    cores); False puts every copy in a worker, where a SUMO crash cannot take the learner down."""

    @classmethod
    def resolve(cls, algo: str, num_threads: int = 1, update_threads: int | None = None,
                env_in_learner: bool = True, updates_default: int | None = None) -> Resources:
        """The settings for a run of ``algo``, defaults filled in; ValueError naming a bad one.
        ``updates_default``: the algorithm's own update threads (its registry entry's
        ``update_threads``; None where its updates have no threads of their own)."""
        if isinstance(num_threads, bool) or not isinstance(num_threads, int) \
                or not 1 <= num_threads <= MAX_THREADS:
            raise ValueError(f"--num-threads={num_threads!r} is out of range: allowed is 1..{MAX_THREADS}")
        if update_threads is None:
            update_threads = updates_default
        elif updates_default is None:
            raise ValueError(f"--update-threads applies to the updates of QMIX and VDN only (this run is "
                             f"{algo}: its updates run on --num-threads)")
        elif isinstance(update_threads, bool) or not isinstance(update_threads, int) \
                or not 1 <= update_threads <= MAX_THREADS:
            raise ValueError(f"--update-threads={update_threads!r} is out of range: "
                             f"allowed is 1..{MAX_THREADS}")
        return cls(num_threads, update_threads, env_in_learner)

    def apply(self, model=None) -> None:
        """Set the learner's torch threads, and the model's update threads where it has them."""
        import torch as th

        th.set_num_threads(self.num_threads)
        if model is not None and self.update_threads is not None:
            model.update_threads = self.update_threads
