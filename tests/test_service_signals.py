"""The deployment's long-running commands (host, satellite, robot-sim, status --watch) stop on
SIGINT as on SIGTERM: both set the one event their loops wait on. That each process then ends
within 5 s of its signal, its router gone first, is checked end to end in test_deploy_demo."""

from __future__ import annotations

import os
import signal

import pytest

from vista_cli.deploy import _stop_on_signals


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_sets_the_services_stop_event(sig):
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        stop = _stop_on_signals()
        assert not stop.is_set()
        os.kill(os.getpid(), sig)
        assert stop.wait(5.0)  # the handler ran: no KeyboardInterrupt, no exit, the loop ends itself
    finally:
        for s, h in before.items():
            signal.signal(s, h)
