"""mentaltrack: learned and classical mental tracking on one explicit robot model.

An implementation of Hiraki, Sashima & Phillips, "Mental Tracking: A
Computational Model of Spatial Development". Subpackages, in the one direction
their dependencies point:

``dynamics`` <- ``sensors`` <- ``controllers`` <- ``learners`` <- ``trackers``
<- ``tasks`` <- ``cli``.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
