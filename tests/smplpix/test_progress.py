"""Progress bars: a live bar in a terminal, a few plain lines in a log."""

import io

import pytest

from smplpix.runs import progress
from smplpix.runs.progress import progress_bar


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_log_gets_plain_lines_every_tenth_not_one_redraw_per_item():
    log = io.StringIO()
    for _ in progress_bar(range(1000), desc="render", unit="frame", stream=log):
        pass
    text = log.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert 10 <= len(lines) <= 12  # the start, each tenth, the end (not 1000 redraws)
    assert lines[-1].startswith("render: 100% 1000/1000 frame")
    assert "#" not in text  # no bar drawing in a log


def test_a_log_line_also_comes_every_interval_between_tenths(monkeypatch):
    clock = iter(float(t) for t in range(0, 10_000, 4))  # 4 s per item: an interval every 3rd item
    monkeypatch.setattr(progress.time, "monotonic", lambda: next(clock))
    log = io.StringIO()
    bar = progress_bar(total=1000, desc="train", unit="s", stream=log)
    for _ in range(9):  # 0.9 % of the total: no tenth passed
        bar.update(1)
    bar.close()
    assert 3 <= len(log.getvalue().splitlines()) <= 5


def test_a_budget_bar_ended_early_says_where_it_stopped():
    log = io.StringIO()
    bar = progress_bar(
        total=300, desc="train", unit="s", stream=log, bar_format="{desc}: {percentage:3.0f}%|{bar}| {n}"
    )
    bar.update(70)
    bar.close()
    assert log.getvalue().splitlines()[-1] == "train:  23% 70"


@pytest.mark.parametrize("disable", [False, True])
def test_a_terminal_gets_tqdm_redraws_unless_disabled(disable):
    terminal = Terminal()
    for _ in progress_bar(range(50), desc="x", stream=terminal, disable=disable):
        pass
    assert ("\r" in terminal.getvalue()) is not disable
