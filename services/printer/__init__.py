"""The printer side: the Marlin host protocol, the serial link, the print runner, the daemon, the simulator."""
