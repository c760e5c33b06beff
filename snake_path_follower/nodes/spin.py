"""
The one `main` every node of this package shares: create, spin, shut down (the Jazzy idiom).

A node whose start-up fails on bad configuration (an invalid parameter, a CAN bus that cannot
be opened, a path file that cannot be read) logs why and the process exits 1; Ctrl-C and an
external shutdown end it cleanly with 0, also while the node is still starting.
"""

import gc

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.executors import SingleThreadedExecutor

# What every node refuses at start with 'invalid parameters: <reason>'.
PARAMETER_ERRORS = (InvalidParameterTypeException, InvalidParameterValueException)


def make_executor(node, context=None):
    """
    Return the executor `node` is spun with: its class's EXECUTOR_THREADS (default 1).

    One thread, the single-threaded executor, is the default: rclpy's MultiThreadedExecutor
    rebuilds its wait set in a busy loop whenever a callback of a mutually exclusive group
    runs while another entity of that group is ready, and that loop takes the GIL from
    everything else in the process. A node with callbacks that block (the bridge's enable
    service waits for the drives) asks for more threads.
    """
    threads = getattr(node, 'EXECUTOR_THREADS', 1)
    if threads == 1:
        return SingleThreadedExecutor(context=context)
    return MultiThreadedExecutor(num_threads=threads, context=context)


def run_node(make_node, name, args=None, *, start_errors=None):
    """
    Create a node with `make_node()`, spin it until shutdown and clean up; return the exit code.

    name: the logger that reports a failed start (the node's default name).

    start_errors maps exception types raised while the node is created to the words the log
    puts before the reason, e.g. {(ConfigError, *PARAMETER_ERRORS): 'invalid parameters'}.
    The executor is the node's own (make_executor).
    """
    start_errors = dict(start_errors or {})
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = make_node()
        # What start-up allocated (modules, message types, configuration) lives as long as
        # the process: keep it out of later garbage collections, whose full passes would
        # otherwise stop the timers and the CAN thread for tens of milliseconds.
        gc.collect()
        gc.freeze()
        executor = make_executor(node)
        executor.add_node(node)
        executor.spin()
    except tuple(t for types in start_errors for t in types) as error:
        what = next(text for types, text in start_errors.items() if isinstance(error, types))
        rclpy.logging.get_logger(name).fatal(f'{what}: {error}')
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: B902 - re-raised unless it is the shutdown's own doing
        # Ctrl-C during start-up shuts the context down under the node being built: what
        # then fails (a publisher on a shut-down context) is the shutdown, not an error.
        if rclpy.ok():
            raise
    finally:
        try:
            if node is not None:
                node.destroy_node()
        finally:
            rclpy.try_shutdown()
    return code
