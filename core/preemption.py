"""Preemption: a signal asks the run to stop; the trainer saves a checkpoint and the run exits cleanly.

Clusters stop jobs with a signal and a grace period: Slurm sends SIGTERM on preemption (and the
``--signal`` of the job, submitit's ``USR2`` by default, ``signal_delay_s`` before the time limit).
The handler installed here only sets a flag, because a checkpoint written from inside a signal
handler could catch a half-applied optimizer step. The trainer checks the flag after each update
at a point where its state is consistent, and after each episode of a collection or of the final
evaluation, which can each take minutes, longer than a grace period::

    preemption.check(save)   # save() writes the checkpoint; then Preempted is raised

``experiment.run`` records ``status: preempted`` in ``results.json`` and the CLI exits with code
0. Inside a submitit job the signal is then handed to submitit's own handler, which requeues the
job (Slurm ``scontrol requeue``; the local executor restarts it); the requeued job runs the same
Hydra job in the same run dir, and with ``resume=true`` continues from the latest checkpoint.
After ``kill -9`` nothing runs, so a resumed run restarts from the last periodic checkpoint.

In a distributed run the check is collective: if any rank got the signal, every rank stops at the
same update, so none waits forever in an all-reduce the others have left.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Callable, Sequence
from typing import Any

from vln import distributed
from vln.errors import UserError

log = logging.getLogger("vln")
DEFAULT_SIGNALS = ("SIGTERM", "SIGUSR1")
_received: list[int] = []  # the first signal that asked us to stop
_previous: dict[int, Any] = {}  # the handler each signal had before ours, while ours is installed
_handed: dict[int, Any] = {}  # the same after uninstall(): where hand_over() passes the signal on


class Preempted(BaseException):
    """Raised by a trainer once its checkpoint is saved.

    A BaseException so that a trainer's or an environment's ``except Exception`` cannot swallow it
    on its way to ``experiment.run``.
    """


_installer_pid = [0]


def _signum(name: str) -> int:
    text = str(name).upper()
    text = text if text.startswith("SIG") else f"SIG{text}"
    value = getattr(signal, text, None)
    if not isinstance(value, signal.Signals):
        raise UserError(f"preemption.signals: unknown signal '{name}'")
    return int(value)


def _handler(signum: int, frame: Any) -> None:
    if os.getpid() != _installer_pid[0]:
        # A forked worker (a multiprocessing pool of the env, say) inherits this handler; its
        # parent ends it with SIGTERM, so there it must die as it would have without us.
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)
        return
    if not _received:
        _received.append(signum)
        log.warning("received %s: the run will checkpoint and stop after the current update or episode",
                    signal.Signals(signum).name)


def install(signals: Sequence[str] | None = None) -> None:
    """Catch ``signals`` (default SIGTERM, SIGUSR1; plus submitit's preemption signal in a
    submitit job). Idempotent; does nothing outside the main thread, where Python cannot."""
    if threading.current_thread() is not threading.main_thread():
        log.debug("preemption: not the main thread, signals left alone")
        return
    names = list(DEFAULT_SIGNALS if signals is None else signals)
    if "SUBMITIT_FOLDER" in os.environ:
        names.append(os.environ.get("SUBMITIT_PREEMPT_SIGNAL", "USR2"))
    _installer_pid[0] = os.getpid()
    for signum in dict.fromkeys(_signum(n) for n in names):
        if signum in _previous:
            continue
        _previous[signum] = signal.signal(signum, _handler)


def uninstall() -> None:
    """Put back the handlers :func:`install` replaced, so a process that goes on after the run
    (a notebook, a test session, the next job of a sweep) dies on SIGTERM again. What was
    received, and the handlers to hand it over to, are kept."""
    if threading.current_thread() is not threading.main_thread():
        return
    for signum, previous in _previous.items():
        signal.signal(signum, previous if previous is not None else signal.SIG_DFL)
    _handed.update(_previous)
    _previous.clear()


def install_from(cfg: Any) -> None:
    node = cfg.get("preemption") if cfg is not None else None
    install(list(node.signals) if node is not None and node.get("signals") is not None else None)


def received() -> str | None:
    """Name of the signal this process received, if any (no collective)."""
    return signal.Signals(_received[0]).name if _received else None


def requested() -> bool:
    """Whether the run should stop now. Collective in a distributed run: call it at the same point
    on every rank (once per update)."""
    return distributed.any_rank(bool(_received))


def check(save: Callable[[], Any] | None) -> None:
    """At a consistent point (after an update, a collected or an evaluated episode): if a stop was
    requested, call ``save()`` (on every rank; ``ctx.checkpoints`` writes on rank 0 only) and raise
    :class:`Preempted`. ``save=None`` where there is nothing new to keep (evaluation: a resumed run
    plays it again from its first episode)."""
    if not requested():
        return
    where = save() if save is not None else None
    distributed.barrier()  # rank 0's checkpoint is complete before any rank leaves
    kept = f"checkpoint {where}" if where is not None else "no new checkpoint"
    raise Preempted(f"stopped by {received() or 'another rank'}; {kept}")


def hand_over() -> None:
    """Give the signal to whoever handled it before us: submitit's handler requeues the job (and
    exits the process); Python's default handlers are not called (the run already stopped cleanly).
    """
    if not _received:
        return
    previous = _previous.get(_received[0], _handed.get(_received[0]))
    if callable(previous):
        previous(_received[0], None)
