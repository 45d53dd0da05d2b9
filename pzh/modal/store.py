"""What the modal integrator keeps on a model between runs (:class:`ModalStore`, in
``model.derived.modal``): the symbolic pieces, the last linearisations, the accepted step
plans, and scratch arrays."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from pzh.memo import Memo
from pzh.model import UnitModel

if TYPE_CHECKING:
    from pzh.modal.form import Symbolic


@dataclass(eq=False)
class ModalStore:
    """One model's modal store: the model-level pieces (built once), the last eight
    linearisations by reference state and parameters, the last 32 accepted step plans by
    grid, tolerances and parameters, and the scratch arrays of the last run's shapes."""

    symbolic: Symbolic | None = None
    forms: Memo = field(default_factory=lambda: Memo(keep=8))
    plans: Memo = field(default_factory=lambda: Memo(keep=32))
    scratch: Any = field(default_factory=lambda: Scratch())


_NEW_STORE = threading.Lock()


def modal_store(model: UnitModel) -> ModalStore:
    """The model's :class:`ModalStore`, made on first use."""
    if model.derived.modal is None:
        with _NEW_STORE:
            if model.derived.modal is None:
                model.derived.modal = ModalStore()
    return model.derived.modal


class Scratch:
    """Scratch arrays kept on a model between modal runs, by shape and type (those of its
    last run): a fresh page costs about 2 us on the machines measured, so the 5 800 page
    faults of a 1 s run at 50 Hz cost 12 ms, more than some of the loops that fill them.
    Concurrent runs lease different arrays."""

    def __init__(self) -> None:
        self.free: dict[tuple, list[np.ndarray]] = {}
        self.lock = threading.Lock()


class Lease:
    """The scratch arrays of one run: ``lease(shape, dtype)`` is ``np.empty`` from the pool;
    :meth:`release` gives them back when the run is done with them."""

    def __init__(self, pool: Scratch) -> None:
        self.pool, self.taken = pool, []

    def __call__(self, shape: tuple, dtype: type = float) -> np.ndarray:
        key = (tuple(shape), np.dtype(dtype).str)
        with self.pool.lock:
            stack = self.pool.free.get(key)
            a = stack.pop() if stack else None
        if a is None:
            a = np.empty(shape, dtype)
        self.taken.append(a)
        return a

    def release(self) -> None:
        keys = {(a.shape, a.dtype.str) for a in self.taken}
        with self.pool.lock:
            for key in [k for k in self.pool.free if k not in keys]:
                del self.pool.free[key]  # another grid's: the next run is likely this one's
            for a in self.taken:
                stack = self.pool.free.setdefault((a.shape, a.dtype.str), [])
                if len(stack) < 2:
                    stack.append(a)
        self.taken = []


def lease(model: UnitModel) -> Lease:
    """A lease on the model's scratch arrays for one run."""
    return Lease(modal_store(model).scratch)
