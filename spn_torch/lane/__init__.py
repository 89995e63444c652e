"""Lane-following application: data side.

Modules:

* :mod:`spn_torch.lane.render` -- synthetic track renderer, track geometry and the expert driver.
* :mod:`spn_torch.lane.preprocess` -- frame preprocessing (grayscale, Otsu binarization,
  quantization, histogram equalization) as TorchScript-able torch ops.
* :mod:`spn_torch.lane.data` -- loaders and writers for the Moraes-Salvatore ``.npy`` data set
  and for recordings in the original robot project's layout.

Frames are uint8 arrays of shape ``(45, 80, 3)`` in BGR order; labels are ``0 = UP``,
``1 = LEFT``, ``2 = RIGHT``.
"""

from deploy.spec import FRAME_HEIGHT, FRAME_WIDTH, LABEL_NAMES  # noqa: F401 - the contract, defined once
