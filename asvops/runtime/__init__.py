"""The real-time loop: the pure step function, the clock and scheduler, watchdogs and the safe stop."""
