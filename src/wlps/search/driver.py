"""The one driver loop: a search asks for samples, a sampler draws them, the search is told.

Every search (:class:`~wlps.search.base.PolicySearch` and its configurations,
:class:`~wlps.search.parameter.ParameterWLPS`, the baselines' per-trial classes, the
:class:`~wlps.search.race.Race` of candidate searches) offers the :class:`Search` protocol,
and :func:`drive` runs any of them against any sampler. ``ask()`` returns one sample request
(what the sampler acts with: a parameter vector, a bound policy, or a table of one parameter
vector per episode) or a list of :class:`Request` (one per candidate of a race, each naming the
sampler stream it is drawn on); ``tell`` takes one batch, or the list of batches in the order
of the requests.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol, runtime_checkable

__all__ = ["Search", "Request", "drive"]


@runtime_checkable
class Search(Protocol):
    """What every search offers (a structural type: no base class to inherit)."""

    @property
    def done(self) -> bool:
        """Whether the search has stopped (``stop_reason`` says why)."""

    @property
    def stop_reason(self) -> str | None:
        """Why the search stopped ("max_iter", "diverged", ...), None while it runs."""

    def ask(self) -> Any:
        """The next sample request, or a list of :class:`Request`."""

    def tell(self, batch) -> Any:
        """Update on the batch (or batches) of the last ``ask()``."""

    def stop_diverged(self, why: str) -> None:
        """Stop because the environment diverged while sampling."""

    def result(self) -> Any:
        """What the search has found so far."""


@dataclass(frozen=True)
class Request:
    """One sample a search asks for: act with ``policy`` on the sampler stream ``key``.

    Attributes
    ----------
    policy : what the sampler of stream ``key`` acts with (a parameter vector, a bound policy,
        or a table ``(episodes, P)``).
    key : int
        The sampler stream: a race draws every candidate on its own (its own env and random
        numbers), so a candidate's episodes never continue another's.
    """

    policy: Any
    key: int = 0


def drive(search: Search, sample: Callable, progress: Callable | None = None):
    """Run ``search`` until it is done; return ``search.result()``.

    ``sample(request)`` returns a :class:`~wlps.rollout.Batch`, or None when the environment
    diverged. After a single request, None stops the search with reason "diverged"; a list of
    :class:`Request` from ``ask()`` is sampled request by request and told as a list, None
    entries included (a race drops the candidate whose sampling diverged and goes on).
    ``progress(k)`` is called after every ``tell`` with the number of batches it took.
    """
    while not search.done:
        asked = search.ask()
        if isinstance(asked, list):
            batches = [sample(request) for request in asked]
            search.tell(batches)
        else:
            batch = sample(asked)
            if batch is None:
                search.stop_diverged("sampling diverged")
                break
            batches = [batch]
            search.tell(batch)
        if progress is not None:
            progress(len(batches))
    return search.result()
