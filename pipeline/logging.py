"""Logging and progress, one format everywhere.

- :func:`get_logger` gives a logger that writes to stderr and, when ``log_file`` is given, to
  that file too (the Snakemake rule's ``log:``).
- :func:`stage_log` is the context a workflow job runs in: it opens the job's log, logs an
  exception that escapes (an :class:`~scenemi.errors.InputError` as its one-line message,
  anything else with its traceback) so the failed job's log says why, re-raises, and closes.
- :func:`progress` is tqdm on a terminal, and periodic log lines when not on a TTY (Snakemake
  jobs, cluster logs), so long jobs show progress in their log.
"""
from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
from pathlib import Path
from typing import Iterable, Iterator

from tqdm import tqdm

from scenemi.errors import InputError

#: The one log format.
LOG_FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"
DATE_FORMAT = "%Y-%m-%d %H:%M:%S"

_lock = threading.Lock()


def _formatter() -> logging.Formatter:
    return logging.Formatter(LOG_FORMAT, DATE_FORMAT)


def get_logger(name: str, log_file: str | os.PathLike | None = None, level: int = logging.INFO) -> logging.Logger:
    """A logger writing ``LOG_FORMAT`` lines to stderr, and to ``log_file`` when given.

    Without ``log_file`` it is the registered logger ``name`` (set up once, idempotent).
    With ``log_file`` it is a fresh logger of that name, not shared with anyone (two jobs in
    one process never write into each other's logs); the file is appended to and its parent
    folder created. Close it with :func:`close_logger`.
    """
    if log_file is None:
        logger = logging.getLogger(name)
        with _lock:
            if not any(getattr(h, "_scenemi", False) for h in logger.handlers):
                h = logging.StreamHandler(sys.stderr)
                h.setFormatter(_formatter())
                h._scenemi = True  # type: ignore[attr-defined]
                logger.addHandler(h)
                logger.propagate = False
            logger.setLevel(level)
        return logger

    logger = logging.Logger(name, level)  # unregistered on purpose: private to this job
    logger.propagate = False
    sh = logging.StreamHandler(sys.stderr)
    sh.setFormatter(_formatter())
    logger.addHandler(sh)
    path = Path(log_file)
    path.parent.mkdir(parents=True, exist_ok=True)
    fh = logging.FileHandler(path, mode="a", encoding="utf-8")
    fh.setFormatter(_formatter())
    logger.addHandler(fh)
    return logger


def close_logger(logger: logging.Logger) -> None:
    """Flush and close the file handlers of a logger from :func:`get_logger`."""
    for h in list(logger.handlers):
        if isinstance(h, logging.FileHandler):
            h.close()
            logger.removeHandler(h)


@contextlib.contextmanager
def stage_log(stage: str, log_file: str | os.PathLike | None = None) -> Iterator[logging.Logger]:
    """Run one job with its log: ``with stage_log("frames", log[0]) as log: ...``.

    An exception leaving the block is written to the log (an ``InputError`` as its clear
    one-line message, others with traceback) and re-raised, so a failed job's log names the
    problem.
    """
    logger = get_logger(stage, log_file)
    try:
        yield logger
    except InputError as e:
        logger.error("%s", e)
        raise
    except BaseException as e:  # noqa: BLE001 - logged, then re-raised
        logger.exception("%s failed: %s: %s", stage, type(e).__name__, e)
        raise
    finally:
        close_logger(logger)


class _LogWriter:
    """A file-like object for tqdm that turns its status lines into log records."""

    def __init__(self, logger: logging.Logger):
        self.logger = logger
        self._last = None

    def write(self, s: str) -> int:
        line = s.replace("\r", "").strip()
        if line and line != self._last:
            self.logger.info("%s", line)
            self._last = line
        return len(s)

    def flush(self) -> None:
        pass


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def progress(iterable: Iterable | None = None, *, total: int | None = None, desc: str | None = None,
             logger: logging.Logger | None = None, unit: str = "it", log_interval: float = 10.0,
             **kwargs) -> tqdm:
    """tqdm to the terminal when stderr is a TTY; otherwise tqdm status lines sent to
    ``logger`` (default: the ``scenemi`` logger) every ``log_interval`` seconds, plus the
    first and the last. Use like tqdm (iterate, or ``update()``; close it or use ``with``).
    """
    if _isatty(sys.stderr):
        return tqdm(iterable, total=total, desc=desc, unit=unit, **kwargs)
    if logger is None:
        logger = get_logger("scenemi")
    return tqdm(iterable, total=total, desc=desc, unit=unit, file=_LogWriter(logger),
                mininterval=log_interval, maxinterval=max(log_interval, 10.0) * 6,
                ascii=True, ncols=80, dynamic_ncols=False, **kwargs)
