"""Where a seat of an env copy sits among SB3's rows, in one place: copy c's seat s is row
``c * n_seats + s`` (SB3 sees ``n_copies * n_seats`` sub-environments), and what belongs to a
whole copy (its episode summary) goes on the copy's first row."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

# learner seats per env copy by default (the seat layer's; a scenario whose CAVs outnumber them
# gets more: sb3_diffrew.vec.seats.default_n_seats)
DEFAULT_SEATS = 8


@dataclass(frozen=True)
class SeatLayout:
    n_copies: int
    n_seats: int

    @classmethod
    def of(cls, venv) -> SeatLayout:
        """The layout of a seat VecEnv (or any VecEnv with ``n_seats`` rows per copy)."""
        return cls(int(venv.num_envs) // int(venv.n_seats), int(venv.n_seats))

    @property
    def n_rows(self) -> int:
        return self.n_copies * self.n_seats

    def rows(self, c: int) -> slice:
        """Copy ``c``'s rows."""
        return slice(c * self.n_seats, (c + 1) * self.n_seats)

    def first_row(self, c: int) -> int:
        """The row that carries what belongs to copy ``c`` as a whole."""
        return c * self.n_seats

    def rows_of(self, copies: Sequence[int]) -> np.ndarray:
        """The rows of ``copies``, in their order."""
        return (np.asarray(copies, dtype=np.int64)[:, None] * self.n_seats + np.arange(self.n_seats)).ravel()

    def by_copy(self, values: np.ndarray) -> np.ndarray:
        """Per-row values as (n_copies, n_seats, ...)."""
        return np.asarray(values).reshape(self.n_copies, self.n_seats, *np.shape(values)[1:])

    def to_rows(self, per_copy: np.ndarray) -> np.ndarray:
        """Per-copy values repeated on every row of the copy."""
        return np.repeat(per_copy, self.n_seats, axis=0)
