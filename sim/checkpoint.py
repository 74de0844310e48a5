"""Loading a trainer's checkpoint (both trainers): a damaged or foreign file is one line naming it;
the CPU thread count a run started with, recorded in its checkpoints and used again on resume."""
from __future__ import annotations

from pathlib import Path

from .errors import ConfigError


def load_checkpoint(path: str | Path, *, required: str, not_ours: str, restart: str) -> dict:
    """``torch.load`` of ``path`` (on the CPU) as a dict holding the key ``required``.

    A truncated or damaged file raises :class:`ConfigError` saying so and ``restart`` (what
    deleting it does); a readable file of another kind raises ``not_ours``."""
    import torch

    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001  (truncated or damaged: torch raises several types)
        raise ConfigError(str(path), None, f"damaged or truncated checkpoint ({type(e).__name__}: {e}); "
                          f"delete it to {restart}") from None
    if not isinstance(state, dict) or required not in state:
        raise ConfigError(str(path), None, not_ours)
    return state


# --- the CPU thread count a run started with ------------------------------------------------------
# torch's CPU reductions (convolution backward, batch norm, sums) split their work by
# torch.get_num_threads(), so float results depend on it: a run started with 2 threads and resumed
# with OMP_NUM_THREADS=1 ended with other bytes than the uninterrupted run. Each checkpoint records
# the count (THREADS_KEY) and a resumed run uses that count again (resume_threads); kept_threads
# gives the caller's count back when the training call returns.
THREADS_KEY = "cpu_threads"


def cpu_threads() -> int:
    """torch's intra-op CPU thread count now (what a checkpoint records under :data:`THREADS_KEY`)."""
    import torch

    return int(torch.get_num_threads())


def resume_threads(state: dict, path: str | Path, log) -> None:
    """Run on with the CPU thread count the checkpoint ``state`` (read from ``path``) recorded.

    Sets :func:`torch.set_num_threads` to it when this process has another count and says so with
    ``log(line)``; raises :class:`ConfigError` if torch does not take it. A checkpoint written before
    the count was recorded keeps this process's count (logged: the bytes then match an uninterrupted
    run only if that one had the same count)."""
    import torch

    now = cpu_threads()
    rec = state.get(THREADS_KEY)
    if rec is None:
        log(f"{path} does not record its CPU thread count (an older checkpoint): resuming with this process's "
            f"{now}; the result matches an uninterrupted run only if that one ran with {now} too")
        return
    rec = int(rec)
    if rec == now:
        return
    torch.set_num_threads(rec)
    got = cpu_threads()
    if got != rec:
        raise ConfigError(str(path), THREADS_KEY, f"expected torch to take the {rec} CPU thread(s) this run started "
                          f"with (its float results depend on the count), got {got}; restart the run in another "
                          f"--out folder")
    log(f"resuming with the {rec} CPU thread{'s' if rec != 1 else ''} this run started with (this process had {now}; "
        f"OMP_NUM_THREADS / torch.set_num_threads): CPU results depend on the count")


class kept_threads:
    """``with kept_threads():`` gives torch's CPU thread count back on exit (a resumed run may set
    the one it started with, :func:`resume_threads`; the caller's count stays its own)."""

    def __enter__(self) -> "kept_threads":
        self.before = cpu_threads()
        return self

    def __exit__(self, *exc) -> None:
        import torch

        if cpu_threads() != self.before:
            torch.set_num_threads(self.before)
