"""The simulated world, pure physics and localisation: unicycle dynamics with actuation gains
(``dynamics``) and the bounded localisation noise model (``localisation``)."""

__all__ = ["dynamics", "localisation"]
