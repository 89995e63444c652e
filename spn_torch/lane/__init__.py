"""Lane-following application: data side.

Modules:

* :mod:`spn_torch.lane.world` -- synthetic worlds: track geometry, camera, appearance, the
  renderer, the expert labeller and data-set generation (:mod:`spn_torch.lane.render` re-exports
  the common names in one import).
* :mod:`spn_torch.lane.sim` -- the closed-loop simulator: kinematics, latency clock, lane
  tracker and the :class:`~spn_torch.lane.sim.Simulation` step loop.
* :mod:`spn_torch.lane.preprocess` -- frame preprocessing (grayscale, Otsu binarization,
  quantization, histogram equalization) as TorchScript-able torch ops.
* :mod:`spn_torch.lane.data` -- loaders and writers for the Moraes-Salvatore ``.npy`` data set
  and for recordings in the original robot project's layout.

Frames are uint8 arrays of shape ``(45, 80, 3)`` in BGR order; labels are ``0 = UP``,
``1 = LEFT``, ``2 = RIGHT``.
"""

from deploy.spec import FRAME_HEIGHT, FRAME_WIDTH, LABEL_NAMES  # noqa: F401 - the contract, defined once
