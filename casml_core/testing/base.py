"""What every conformance check is: a named, callable :class:`Check`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    pass

__all__ = ["Check"]


@dataclass(frozen=True)
class Check:
    """One named conformance check; call it to run it.

    Parameters
    ----------
    name : str
        The rule, e.g. ``"check_params_frozen"``.
    subject : str
        What is checked (a class or model name), for test ids.
    func : callable
        Runs the check; raises ``AssertionError`` if the rule is broken.
    """

    name: str
    subject: str
    func: Callable[[], None]

    def __call__(self) -> None:
        self.func()

    @property
    def id(self) -> str:
        """``"<subject>-<name>"``, a pytest id."""
        return f"{self.subject}-{self.name}"


def _data(n_train: int = 4, n_states: int = 25, seed: int = 0) -> list[Any]:
    from casml.datasets import synthetic_benchmark

    train, _ = synthetic_benchmark(n_train=n_train, n_states=n_states, seed=seed)
    return train


def _bind(func: Callable[..., None], *args: Any, name: str | None = None) -> Callable[[], None]:
    def run() -> None:
        func(*args)

    run.__name__ = name or func.__name__.lstrip("_")
    return run
