"""
The command-line tools (demo, reproduce, bench) and the helpers only they use.

The top layer: tools may import every other part of the package, nothing imports them
(test/test_layers.py checks it). They start the installed executables as subprocesses
(node_processes), record topics into rosbag2 bags (topic_recorder, recording) and judge or
plot what came out (demo_report, demo_verdict).
"""
