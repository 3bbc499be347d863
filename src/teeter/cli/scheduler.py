"""Reaching a Dask scheduler for ``generate --scheduler``: every way it can fail (nothing there,
something else listening, no workers, lost mid-run) told in one line within a bounded time."""

from __future__ import annotations

from typing import Any

from teeter.cli.common import UsageError, first_line

SCHEDULER_TIMEOUT = 30.0
"""Seconds ``--scheduler`` waits for the scheduler to answer, and then for a worker to join it."""


def dask_client(address: str, timeout: float = SCHEDULER_TIMEOUT) -> Any:
    """A dask Client of the scheduler at ``address`` with at least one worker, or a UsageError
    within about twice ``timeout`` seconds: for an address that is not a Dask scheduler (nothing
    there, or something else listening), and for a scheduler that no worker joins."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise UsageError(
            "--scheduler needs dask[distributed]: python3 -m pip install -e '.[dask]' in teeter's checkout"
        ) from None
    _quiet_distributed()
    identity = _scheduler_identity(address, timeout)
    if not isinstance(identity, dict) or identity.get("type") != "Scheduler":
        raise UsageError(
            f"{address} answered, but not as a Dask scheduler; give the address `dask scheduler` prints"
        )
    try:
        client = Client(address, timeout=f"{timeout}s")
    except Exception as e:  # distributed's errors for a scheduler that went away meanwhile
        raise UsageError(f"cannot reach the Dask scheduler at {address}: {first_line(e)}") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (TimeoutError, OSError):
        client.close(timeout=5)
        raise UsageError(
            f"the Dask scheduler at {address} has no workers (waited {timeout:g} s); "
            f"start one with: dask worker {address}"
        ) from None
    return client


def lost(client: Any, e: BaseException) -> bool:
    """Whether ``e``, raised while ``client`` ran the work, is the scheduler gone (a closed
    connection, cancelled futures) rather than a fault of teeter's own."""
    return type(e).__module__.startswith("distributed") or client.status != "running"


def _quiet_distributed() -> None:
    """Silence distributed's own loggers in this process (each has its own handler): a lost
    scheduler is said once, in one line, not in their reconnect tracebacks."""
    import logging

    names = [n for n in logging.root.manager.loggerDict if n == "distributed" or n.startswith("distributed.")]
    for name in names:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def _scheduler_identity(address: str, timeout: float) -> Any:
    """What the server at ``address`` says it is (a Scheduler's identity), asked over Dask's own
    protocol and given up after ``timeout`` seconds, however the other end behaves."""
    import asyncio

    from distributed.comm import connect

    async def ask() -> Any:
        comm = await connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    try:
        _knock(address, timeout)
        return asyncio.run(asyncio.wait_for(ask(), timeout))
    except TimeoutError:
        raise UsageError(
            f"no Dask scheduler answered at {address} within {timeout:g} s (something else listens "
            "there, or nothing); give the address `dask scheduler` prints, like tcp://HOST:8786"
        ) from None
    except Exception as e:  # distributed's errors: a refused or closed connection, a bad address
        raise UsageError(f"cannot reach a Dask scheduler at {address}: {first_line(e)}") from None


def _knock(address: str, timeout: float) -> None:
    """Open and close a plain TCP connection to a tcp:// ``address``, so that a closed port is
    told at once as refused; Dask's own connect retries a refusal until its timeout, which would
    make it indistinguishable from a silent listener."""
    import socket

    from distributed.comm.addressing import parse_address, parse_host_port

    scheme, location = parse_address(address)
    if scheme == "tcp":
        socket.create_connection(parse_host_port(location), timeout).close()
