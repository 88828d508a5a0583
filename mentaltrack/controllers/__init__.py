"""Gaze controllers: proportional servo and CasADi MPC."""

__all__: list[str] = []
