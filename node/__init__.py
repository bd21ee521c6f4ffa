"""The processes users run: sender, receiver, relay, demo, benchmarks and the ``mocap-node`` CLI."""
