"""Linux netem in a throw-away network namespace: the kernel's own Internet impairments.

Where :mod:`quadstep.teleop.relay` impairs datagrams in a user-space proxy, this module puts
the master and the onboard process in a fresh network namespace (``ip netns add``) whose
loopback interface carries a netem qdisc (``tc qdisc add dev lo root netem ...``): every
datagram between them is then delayed, jittered, lost, duplicated or reordered by the
kernel.  Nothing outside the namespace is touched; the namespace is deleted on exit.

It needs root (or CAP_SYS_ADMIN and CAP_NET_ADMIN), iproute2 (``ip``, ``tc``) and a kernel
with the ``sch_netem`` qdisc.  :func:`probe` tries all of it for real and says what is
missing.

On loopback netem acts once per one-way trip: a datagram sent to a loopback address leaves
through ``lo``'s egress queue, where the qdisc sits, and is received without passing a
queue again.  A request-reply exchange (an echo, COMMAND then FEEDBACK) therefore passes it
twice: the round trip takes ``2 * delay_ms`` and succeeds with probability
``(1 - loss) ** 2``.

Semantics of the parameters, as mapped onto netem:

* ``delay_ms``, ``jitter_ms``: the one-way delay is uniform in
  ``[delay_ms, delay_ms + jitter_ms]``, as in the relay (netem's ``delay D J`` is uniform in
  ``[D - J, D + J]``, so it gets ``D = delay_ms + jitter_ms / 2``, ``J = jitter_ms / 2``);
* ``loss``, ``duplicate``: probabilities (netem ``loss random``, ``duplicate``);
* ``reorder``: netem's meaning, which is *not* the relay's: that share of datagrams is sent
  at once, without the delay, so that it overtakes the delayed others; it needs
  ``delay_ms > 0``.
"""

from __future__ import annotations

import math
import os
import re
import secrets
import shutil
import subprocess
from collections.abc import Sequence
from types import TracebackType
from typing import Any

from quadstep.argtypes import is_real

__all__ = ["Namespace", "NetemError", "netem_arguments", "probe"]

_TIMEOUT = 20.0  # [s] for each ip / tc command
_PROBE = ["netem", "delay", "1ms"]
_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")


class NetemError(RuntimeError):
    """An ``ip`` or ``tc`` command failed; the message has the command and its stderr."""


def _run(argv: Sequence[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(argv), capture_output=True, text=True, timeout=_TIMEOUT, check=False)


def _said(result: subprocess.CompletedProcess[str]) -> str:
    text = (result.stderr or result.stdout or "").strip()
    return text if text else f"exit status {result.returncode}, no message"


def _check_probability(name: str, value: Any) -> float:
    if not is_real(value):
        raise ValueError(f"Namespace {name} = {value!r} must be a real number")
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"Namespace {name} = {value!r} is a probability and must be in [0, 1]")
    return float(value)


def _check_time(name: str, value: Any) -> float:
    if not is_real(value):
        raise ValueError(f"Namespace {name} = {value!r} must be a real number")
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"Namespace {name} = {value!r} [ms] must be finite and >= 0")
    return float(value)


def _ms(value: float) -> str:
    # netem parses times as floats with a unit; microseconds are its resolution.
    return f"{round(value * 1000.0)}us"


def _percent(value: float) -> str:
    return f"{value * 100.0:.6g}%"


def netem_arguments(
    delay_ms: float = 0.0,
    jitter_ms: float = 0.0,
    loss: float = 0.0,
    duplicate: float = 0.0,
    reorder: float = 0.0,
) -> list[str]:
    """The ``netem`` options of ``tc qdisc add ... netem OPTIONS`` for the given impairments.

    Parameters
    ----------
    delay_ms, jitter_ms : float
        One-way delay uniform in ``[delay_ms, delay_ms + jitter_ms]`` [ms], finite, >= 0.
    loss, duplicate : float
        Probabilities in [0, 1].
    reorder : float
        Probability in [0, 1] that a datagram skips the delay (netem's reorder); needs
        ``delay_ms > 0``.

    Returns
    -------
    list of str
        E.g. ``["delay", "50000us", "loss", "random", "20%"]``; empty for no impairment.

    Raises
    ------
    ValueError
        Naming the parameter and the bound it breaks.
    """
    delay_ms = _check_time("delay_ms", delay_ms)
    jitter_ms = _check_time("jitter_ms", jitter_ms)
    loss = _check_probability("loss", loss)
    duplicate = _check_probability("duplicate", duplicate)
    reorder = _check_probability("reorder", reorder)
    if reorder > 0.0 and delay_ms <= 0.0:
        raise ValueError(
            f"Namespace reorder = {reorder!r} needs delay_ms > 0: netem reorders by sending "
            "that share of datagrams without the delay"
        )
    options: list[str] = []
    if delay_ms > 0.0 or jitter_ms > 0.0:
        options += ["delay", _ms(delay_ms + jitter_ms / 2.0)]
        if jitter_ms > 0.0:
            options.append(_ms(jitter_ms / 2.0))
    if loss > 0.0:
        options += ["loss", "random", _percent(loss)]
    if duplicate > 0.0:
        options += ["duplicate", _percent(duplicate)]
    if reorder > 0.0:
        options += ["reorder", _percent(reorder)]
    return options


#: Where iproute2 lives besides PATH (a non-root user's PATH often lacks the sbin dirs).
SBIN_DIRS = ("/usr/sbin", "/sbin")


def find_tools() -> tuple[str, str] | str:
    """Paths of iproute2's ``ip`` and ``tc`` (on PATH or in :data:`SBIN_DIRS`), or why not.

    Returns
    -------
    tuple of str, or str
        ``(ip, tc)``; else a message naming the missing tool.
    """
    search = os.pathsep.join([os.environ.get("PATH", ""), *SBIN_DIRS])
    found = []
    for tool in ("ip", "tc"):
        path = shutil.which(tool, path=search)
        if path is None:
            return f"`{tool}` (iproute2) not installed (not on PATH nor in {', '.join(SBIN_DIRS)})"
        found.append(path)
    return found[0], found[1]


def _unique_name(prefix: str = "qs") -> str:
    return f"{prefix}-{os.getpid()}-{secrets.token_hex(4)}"


def probe() -> str | None:
    """Whether this machine can run netem in a network namespace, tried for real.

    Adds a uniquely named namespace, brings its ``lo`` up, attaches ``netem delay 1ms`` to
    it, and deletes the namespace again.

    Returns
    -------
    str or None
        None when all of it worked; otherwise why not, e.g. "not root ...",
        "`ip` (iproute2) not installed ..." or "kernel has no netem qdisc (sch_netem): ...",
        with the failing command's message.
    """
    tools = find_tools()
    if isinstance(tools, str):
        return tools
    ip, tc = tools
    name = _unique_name("qsprobe")
    try:
        added = _run([ip, "netns", "add", name])
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"`ip netns add` could not run: {e}"
    if added.returncode != 0:
        who = "" if os.geteuid() == 0 else f"not root (uid {os.geteuid()}): "
        return f"{who}cannot create a network namespace: `ip netns add` said: {_said(added)}"
    try:
        up = _run([ip, "-n", name, "link", "set", "lo", "up"])
        if up.returncode != 0:
            return f"cannot bring lo up in a network namespace: {_said(up)}"
        qdisc = _run([ip, "netns", "exec", name, tc, "qdisc", "add", "dev", "lo", "root"] + _PROBE)
        if qdisc.returncode != 0:
            return (
                "kernel has no netem qdisc (sch_netem), or tc cannot attach it: "
                f"`tc qdisc add dev lo root netem delay 1ms` said: {_said(qdisc)}"
            )
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"probing netem failed: {e}"
    finally:
        try:
            _run([ip, "netns", "delete", name])
        except (OSError, subprocess.TimeoutExpired):  # pragma: no cover
            pass
    return None


class Namespace:
    """A network namespace whose loopback carries a netem qdisc, deleted on exit.

    Parameters
    ----------
    name : str, optional
        Namespace name (letters, digits, ``_.-``, at most 64); default a unique
        ``qs-PID-RANDOM``.
    delay_ms, jitter_ms, loss, duplicate, reorder : float
        Impairments of every one-way trip on the namespace's loopback (see the module
        notes: an echo passes the qdisc twice).

    Raises
    ------
    ValueError
        On a bad name or impairment (see :func:`netem_arguments`).

    Notes
    -----
    Nothing is created before ``with`` enters: then the namespace is added, ``lo`` brought
    up and the qdisc attached (:class:`NetemError` if any step fails, the namespace being
    deleted again); on exit, also by an exception, the namespace is deleted.  Processes
    still running inside keep their network namespace until they end; stop them first.
    """

    def __init__(
        self,
        name: str | None = None,
        delay_ms: float = 0.0,
        jitter_ms: float = 0.0,
        loss: float = 0.0,
        duplicate: float = 0.0,
        reorder: float = 0.0,
    ) -> None:
        if name is None:
            name = _unique_name()
        if not isinstance(name, str) or not _NAME.fullmatch(name):
            raise ValueError(
                f"Namespace name {name!r} must be 1..64 characters of letters, digits, '_.-'"
            )
        self.name = name
        self.options = netem_arguments(delay_ms, jitter_ms, loss, duplicate, reorder)
        self.delay_ms = float(delay_ms)
        self.jitter_ms = float(jitter_ms)
        self.loss = float(loss)
        self.duplicate = float(duplicate)
        self.reorder = float(reorder)
        self._created = False

    def argv(self, cmd: Sequence[str]) -> list[str]:
        """Command line running ``cmd`` inside the namespace.

        Parameters
        ----------
        cmd : sequence of str
            Program and arguments.

        Returns
        -------
        list of str
            ``[ip, "netns", "exec", name, *cmd]`` with ``ip`` the path :func:`find_tools`
            found (also where ``/usr/sbin`` is not on PATH).
        """
        tools = find_tools()
        ip = tools[0] if isinstance(tools, tuple) else "ip"
        return [ip, "netns", "exec", self.name, *cmd]

    def popen(self, cmd: Sequence[str], **kw: Any) -> subprocess.Popen[Any]:
        """Start ``cmd`` inside the namespace (``subprocess.Popen`` of :meth:`argv`).

        Parameters
        ----------
        cmd : sequence of str
            Program and arguments.
        **kw
            Passed to :class:`subprocess.Popen`.

        Returns
        -------
        subprocess.Popen
            The process.
        """
        return subprocess.Popen(self.argv(cmd), **kw)

    def _step(self, argv: Sequence[str], what: str) -> None:
        try:
            result = _run(argv)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise NetemError(f"{what}: `{' '.join(argv)}` could not run: {e}") from e
        if result.returncode != 0:
            raise NetemError(f"{what}: `{' '.join(argv)}` said: {_said(result)}")

    def __enter__(self) -> Namespace:
        tools = find_tools()
        if isinstance(tools, str):
            raise NetemError(tools)
        ip, tc = tools
        self._step([ip, "netns", "add", self.name], f"cannot create network namespace {self.name}")
        self._created = True
        try:
            self._step([ip, "-n", self.name, "link", "set", "lo", "up"], "cannot bring lo up")
            self._step(
                [ip, "netns", "exec", self.name, tc, "qdisc", "add", "dev", "lo", "root"]
                + ["netem", *self.options],
                "cannot attach the netem qdisc",
            )
        except BaseException as e:
            try:
                self._delete()
            except NetemError as cleanup:
                e.add_note(f"deleting the namespace afterwards failed too: {cleanup}")
            raise
        return self

    def _delete(self) -> None:
        if not self._created:
            return
        tools = find_tools()
        ip = tools[0] if isinstance(tools, tuple) else "ip"
        self._created = False
        self._step([ip, "netns", "delete", self.name], f"cannot delete namespace {self.name}")

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._delete()
