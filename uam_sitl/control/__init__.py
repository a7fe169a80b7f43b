"""Control laws and the flight cascade: plain, socket-free code (ISMC, SMC, PID)."""
