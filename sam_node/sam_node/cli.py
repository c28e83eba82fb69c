"""The ROS nodes' entry points: ``--help``, start-up, spinning, signals and a clean stop.

Each node's ``main()`` calls :func:`exit_if_help` first: when ``-h``/``--help`` comes before any
``--ros-args``, it prints the node module's docstring (topics, parameters, services) as plain
text for a terminal (:func:`plain_text`: no reST markup) and the standard ROS argument forms,
and exits 0 without initialising ROS or opening any hardware.
Then :func:`init_ros` (SIGINT and SIGTERM end the spin loop instead of interrupting it) and
:func:`spin_node`; :func:`run_node` is the whole pattern.
"""

from __future__ import annotations

import inspect
import re
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

ROS_ARGS_HELP = """\
ROS arguments (after --ros-args):
  -p NAME:=VALUE             set a parameter (e.g. -p rate_hz:=500.0)
  --params-file FILE.yaml    parameters from a file (e.g. config/sim.yaml)
  -r FROM:=TO                remap a topic or service (e.g. -r winch/command:=/other/command)
  -r __ns:=/NAMESPACE        run the node in another namespace (default /sam)
  -r __node:=NAME            rename the node
  --log-level LEVEL          debug | info | warn | error
A running node lists its parameters, with descriptions, units and current values, through the
standard rcl_interfaces ListParameters / DescribeParameters services (ros2 param list / describe)."""


def help_requested(argv: Sequence[str] | None) -> bool:
    args = list(sys.argv[1:] if argv is None else argv)
    if '--ros-args' in args:
        args = args[: args.index('--ros-args')]
    return '-h' in args or '--help' in args


#: ``:role:`target``` (Sphinx cross-references), ``~`` keeping the last component only
_ROLE = re.compile(r':[a-z]+(?::[a-z]+)?:`(~?)([^`<]*?)(?:\s*<[^`>]*>)?`')
_LITERAL = re.compile(r'``(.+?)``')
_INTERPRETED = re.compile(r'(?<![\w`])`([^`]+)`(?![\w`])')
_STRONG = re.compile(r'\*\*([^*]+)\*\*')


def plain_text(doc: str | None) -> str:
    """A reST docstring as plain text for a terminal: literals, roles, interpreted text and bold
    lose their markup (``:class:`~a.B``` -> B, ````x```` -> x), paragraphs stay as written."""

    def role(m: re.Match[str]) -> str:
        target = m.group(2).strip()
        return target.rsplit('.', 1)[-1] if m.group(1) else target

    text = inspect.cleandoc(doc or '')
    text = _ROLE.sub(role, text)
    text = _LITERAL.sub(r'\1', text)
    text = _INTERPRETED.sub(r'\1', text)
    text = _STRONG.sub(r'\1', text)
    return re.sub(r'::$', ':', text, flags=re.MULTILINE)


def stray_arguments(argv: Sequence[str] | None) -> list[str]:
    """The arguments before ``--ros-args`` (``argv`` without the program name; None = ``sys.argv``).

    rcl reads parameters and remaps only after ``--ros-args`` and ignores everything before it
    without a word, so ``sam-sim -p rate_hz:=250.0`` would run at the default rate.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    if '--ros-args' in args:
        args = args[: args.index('--ros-args')]
    return [a for a in args if a not in ('-h', '--help')]


def exit_if_help(argv: Sequence[str] | None, prog: str, doc: str | None) -> None:
    """Print ``prog``'s help (``doc`` as :func:`plain_text`) and exit 0 if ``-h``/``--help`` was
    given before ``--ros-args``."""
    if not help_requested(argv):
        return
    body = plain_text(doc)
    print(f'usage: {prog} [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] [-r FROM:=TO ...]]\n')
    if body:
        print(body + '\n')
    print(ROS_ARGS_HELP)
    raise SystemExit(0)


def quiet_after_shutdown(method: Callable[..., Any]) -> Callable[..., Any]:
    """Decorate a node's callback: an exception raised after its context shut down (Ctrl-C landing
    inside the callback, a publish on the invalidated context) ends it silently instead of the
    executor's FATAL traceback; any other exception propagates as before."""
    import functools

    @functools.wraps(method)
    def wrapper(self: Any, *args: Any, **kwargs: Any) -> Any:
        try:
            return method(self, *args, **kwargs)
        except Exception:
            if not self.context.ok():
                return None
            raise

    return wrapper


def detach_time_source(node: Any) -> bool:
    """Stop rclpy's time source of ``node`` from taking ``/clock``; True if it had one to stop.

    For a node on ``use_sim_time`` that takes ``/clock`` itself (raw, when it needs it) and never
    reads its node clock for time: rclpy's time source would wake the node's executor for every
    ``/clock`` message as well, one per step of a lockstep simulation. The ``use_sim_time``
    parameter keeps its value; the node clock stays where it was.
    """
    source = getattr(node, '_time_source', None)  # rclpy has no public accessor for it
    if source is None:
        return False
    source.detach_node()
    return True


def make_executor(context: Any = None) -> Any:
    """The executor the nodes spin in: rclpy's C++ ``EventsExecutor`` unless ``SAM_EXECUTOR=single``."""
    import os

    if os.environ.get('SAM_EXECUTOR', 'events') == 'single':
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor

    return EventsExecutor(context=context)


#: set by SIGINT/SIGTERM once :func:`init_ros` handles them: the spin loops end
STOP = threading.Event()
#: whether a signal raises KeyboardInterrupt (until :func:`spin_node` starts its executor)
_signals_raise = [True]


def init_ros(args: Sequence[str] | None = None, *, interrupt: bool = True) -> None:
    """``rclpy.init(args)``, with the stack's handling of SIGINT and SIGTERM (in the main thread).

    rclpy's own handler shuts the context down from within the signal, whatever the executor is
    doing, and Python raises KeyboardInterrupt at the next bytecode, which may be in one of the
    executor's Python callbacks. rclpy's C++ ``EventsExecutor`` (7.1.6) interrupted like that
    while it registers its node's entities (an exception out of ``spin_once``: the interrupt, or
    "failed to initialize wait set" on the context shut down under it) keeps callbacks it no longer
    tracks and aborts the process when it is destroyed ("Destroying callback manager with callbacks
    remaining"), as a node stopped in its first milliseconds of spinning can be.

    Here the context stays up until the entry point shuts it down. A signal during start-up
    raises KeyboardInterrupt as usual (start-up ends at once, no executor exists yet); once
    :func:`spin_node` runs, a signal sets :data:`STOP` and nothing else: the spin loop ends within
    its 0.1 s timeout, and the executor and the node are torn down outside any callback.

    ``interrupt=False``: a signal never raises, during start-up either (it sets :data:`STOP`
    only), for an entry point whose own teardown must run to its end whenever the signal comes
    (sam-record empties its subscriptions into the bag and closes it).
    """
    import rclpy

    argv = list(args) if args is not None else None
    if threading.current_thread() is not threading.main_thread():
        rclpy.init(args=argv)  # signals are the main thread's: rclpy's default handling
        return
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    _signals_raise[0] = interrupt
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)


def _on_signal(signum: int, _frame: Any) -> None:
    STOP.set()
    if _signals_raise[0]:
        raise KeyboardInterrupt


def spin(executor: Any, until: Callable[[], bool] | None = None) -> None:
    """Spin ``executor`` until its context shuts down, a signal comes (:data:`STOP`) or ``until()``
    is true.

    A loop of ``spin_once`` rather than ``spin()``: the Jazzy ``EventsExecutor``'s own ``spin()``
    delivers no callbacks (rclpy 7.1.6), its ``spin_once`` does.
    """
    import rclpy

    while rclpy.ok() and not STOP.is_set() and not (until is not None and until()):
        executor.spin_once(timeout_sec=0.1)


def spin_node(node: Any, until: Callable[[], bool] | None = None, executor: Any = None) -> None:
    """:func:`spin` ``node`` in its own :func:`make_executor` (or in ``executor``), which lets go
    of the node's entities when it ends, however it ends.

    The ``EventsExecutor`` registers a callback with rcl for every entity of its nodes; destroyed
    with one still registered it aborts the process: from here on (see :func:`init_ros`) a
    signal no longer raises, and the teardown steps are finished whatever interrupts them (a
    node started without :func:`init_ros` still gets rclpy's KeyboardInterrupt).
    """
    _signals_raise[0] = False
    if executor is None:
        executor = make_executor(node.context)
    try:
        executor.add_node(node)
        spin(executor, until)
    finally:
        if release(executor, node):
            raise KeyboardInterrupt


def release(executor: Any, node: Any) -> bool:
    """The executor's teardown: take ``node`` out of ``executor``, then shut the executor down,
    each step to its end whatever interrupts it; True if a KeyboardInterrupt came meanwhile."""
    interrupted = _finish(lambda: executor.remove_node(node))
    return _finish(executor.shutdown) or interrupted


def _finish(step: Callable[[], Any]) -> bool:
    """Run ``step`` to its end, retrying it after any KeyboardInterrupt; True if one came."""
    interrupted = False
    while True:
        try:
            step()
            return interrupted
        except KeyboardInterrupt:
            interrupted = True


def run_node(prog: str, make_node: Callable[[], Any], errors: tuple[type[BaseException], ...] = (),
             argv: Sequence[str] | None = None, doc: str | None = None, *,
             until: Callable[[Any], bool] | None = None, before_spin: Callable[[Any], None] | None = None,
             error_code: int = 1, exit_code: Callable[[Any], int] | None = None,
             failure: Callable[[Any], str | None] | None = None) -> int:
    """Every node's ``main()``: --help, init, make the node, spin, one teardown; the exit code.

    - ``errors``: the node's own start-up errors (invalid parameters, a bus that cannot open ...),
      besides :class:`sam_node.params.ParameterError`: printed as one ``ERROR: prog: ...`` line
      on stderr, exit ``error_code``. rclpy's parameter type/value exceptions get the same
      treatment, with the usual cause (a float parameter written without a decimal point) spelled out.
    - ``before_spin(node)``: runs once the node exists, before it spins (start its threads ...).
    - ``until(node)``: the node finishes by itself once it is true.
    - after the teardown, ``failure(node)``: a reason the run failed (printed, exit 1) or None;
      ``exit_code(node)``: the exit code of a run that ended without an error.
    """
    import rclpy
    from rclpy.exceptions import (
        InvalidParameterTypeException,
        InvalidParameterValueException,
    )
    from rclpy.executors import ExternalShutdownException

    from .params import ParameterError

    exit_if_help(argv, prog, doc)
    stray = stray_arguments(argv)
    if stray:
        print(f'ERROR: {prog}: {" ".join(stray)!r} comes before --ros-args, where ROS would ignore it; '
              f'parameters and remaps go after it: {prog} --ros-args -p NAME:=VALUE -r FROM:=TO (see --help)',
              file=sys.stderr, flush=True)
        return 2
    init_ros(argv)
    node = None
    rc = 0
    try:
        node = make_node()
        if before_spin is not None:
            before_spin(node)
        spin_node(node, until=None if until is None else (lambda: until(node)))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ParameterError, *errors) as exc:  # before RuntimeError: a node's error may be one
        # printed (not only logged): the last thing the operator sees in the terminal
        print(f'ERROR: {prog}: {exc}', file=sys.stderr, flush=True)
        rc = error_code
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        print(f'ERROR: {prog}: {exc} (floating-point parameters need a decimal point, e.g. 500.0)',
              file=sys.stderr, flush=True)
        rc = error_code
    except RuntimeError:
        # Ctrl-C/SIGINT landing inside rclpy's C++ message conversion surfaces as a RuntimeError
        # ("Unable to convert call argument"): a clean stop.
        if rclpy.ok() and not STOP.is_set():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if rc == 0 and node is not None and failure is not None:
        reason = failure(node)
        if reason:
            print(f'ERROR: {prog}: {reason}', file=sys.stderr, flush=True)
            return 1
    if rc == 0 and node is not None and exit_code is not None:
        return exit_code(node)
    return rc
