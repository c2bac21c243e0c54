"""Reading a topic batch by batch, as :func:`exo_hil.log.file.read_log` streams it:
the channel readers' tests hold every batching to the whole-topic read."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from exo_hil.log.file import SessionLog, TopicReader
from exo_hil.log.messages import Messages

#: the batch sizes every columnar reader is tried at: one message a batch (every
#: boundary), and a few
BATCHES = (1, 3)


def streamed(
    messages: list[bytes], make_reader: Callable[[SessionLog], TopicReader], batch: int
) -> SessionLog:
    """A log whose topic ``make_reader`` read ``messages`` (log time ``i`` each) in
    batches of ``batch`` messages; what it found is in the log's cache."""
    log = SessionLog(path=Path("x.mcap"))
    reader = make_reader(log)
    pairs = list(enumerate(messages))
    for k in range(0, len(pairs), batch):
        reader.feed(Messages(pairs[k : k + batch]).packed())
    reader.finish()
    return log
