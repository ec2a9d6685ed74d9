"""acesel_ros: visual relocalization by scene coordinate regression (ACE) with
attention + edge sampled training buffers."""

__version__ = "0.1.0"
