"""autonav: autonomous X-ray-guided navigation of magnetic microrobots."""

__version__ = "0.1.0"
