"""Jordan-Rumelhart forward and inverse models and their distal-teacher training."""

__all__: list[str] = []
