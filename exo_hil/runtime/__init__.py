"""The HIL runtime: the one place that joins bus, codec, controller, clock and recorder."""
