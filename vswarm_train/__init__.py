"""vswarm-train: autolabel tripod drone footage, train, evaluate and export a YOLOv3-tiny detector.

Stages, one module each, data flowing one way: ``synth`` (synthetic flights), ``label``
(background-subtraction labelling), and the formats they share (``formats``, ``camera``).
"""

__version__ = "0.1.0"
