"""Ctrl-C held while a block runs (legibml.interrupts): the block completes, then the interrupt is raised."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from legibml.interrupts import interrupts_held


def test_an_interrupt_during_the_block_is_raised_after_it() -> None:
    handler = signal.getsignal(signal.SIGINT)
    done = []
    with pytest.raises(KeyboardInterrupt):
        with interrupts_held():
            os.kill(os.getpid(), signal.SIGINT)
            done.append(True)  # the block runs to its end
    assert done == [True]
    assert signal.getsignal(signal.SIGINT) is handler  # the handler is put back


def test_a_quiet_block_raises_nothing_and_restores_the_handler() -> None:
    handler = signal.getsignal(signal.SIGINT)
    with interrupts_held():
        value = 3
    assert value == 3
    assert signal.getsignal(signal.SIGINT) is handler


def test_an_error_in_the_block_passes_through_with_the_handler_restored() -> None:
    handler = signal.getsignal(signal.SIGINT)
    with pytest.raises(ValueError):
        with interrupts_held():
            raise ValueError("inside")
    assert signal.getsignal(signal.SIGINT) is handler


def test_outside_the_main_thread_the_block_just_runs() -> None:
    found: list[int] = []

    def work() -> None:
        with interrupts_held():
            found.append(4)

    worker = threading.Thread(target=work)
    worker.start()
    worker.join()
    assert found == [4]
