"""Pure control mathematics: closed-loop Jacobian, velocity-form PID, stage-1 design, stage-2 compensation."""
