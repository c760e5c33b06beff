"""
The one `main` every node of this package shares: create, spin, shut down (the Jazzy idiom).

A node whose start-up fails on bad configuration (an invalid parameter, a CAN bus that cannot
be opened, a path file that cannot be read) logs why and the process exits 1; Ctrl-C and an
external shutdown end it cleanly with 0.
"""

import gc

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.executors import SingleThreadedExecutor

# What every node refuses at start with 'invalid parameters: <reason>'.
PARAMETER_ERRORS = (InvalidParameterTypeException, InvalidParameterValueException)


def run_node(make_node, name, args=None, *, start_errors=None, threads=4):
    """
    Create a node with `make_node()`, spin it until shutdown and clean up; return the exit code.

    name: the logger that reports a failed start (the node's default name).

    start_errors maps exception types raised while the node is created to the words the log
    puts before the reason, e.g. {(ConfigError, *PARAMETER_ERRORS): 'invalid parameters'}.
    threads: the multi-threaded executor's threads, so that each callback group of the node
    (step timer, subscriptions, services) can run without waiting for the others.
    """
    start_errors = dict(start_errors or {})
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        # What start-up allocated (modules, message types, configuration) lives as long as
        # the process: keep it out of later garbage collections, whose full passes would
        # otherwise stop the timers and the CAN thread for tens of milliseconds.
        gc.collect()
        gc.freeze()
        # One thread: the single-threaded executor (rclpy warns about a multi-threaded one).
        executor = SingleThreadedExecutor() if threads == 1 else MultiThreadedExecutor(
            num_threads=threads)
        executor.add_node(node)
        executor.spin()
    except tuple(t for types in start_errors for t in types) as error:
        what = next(text for types, text in start_errors.items() if isinstance(error, types))
        rclpy.logging.get_logger(name).fatal(f'{what}: {error}')
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
