"""Raspberry Pi driver for the lane-following robot (no training dependencies).

Modules (each imports only the standard library, numpy, cv2, nxt, tornado (the web view) and --
lazily -- torch):

* :mod:`deploy.spec` -- the contract (actions, frame shape, pixel/class indices, policy schema)
  and the exit codes; ``spn_torch.lane`` imports it too.
* :mod:`deploy.decision` -- the one decision rule (argmax, confidence floor, OOD gate with
  patience, power scale), shared with the simulator.
* :mod:`deploy.numpy_preprocess` -- frame preprocessing in numpy, bit-exact with the policy's.
* :mod:`deploy.numpy_runtime` -- evaluator of ``policy.npz`` (compiled SPN arrays) in numpy.
* :mod:`deploy.runtime` -- :func:`load_policy`: ``policy.pt`` (TorchScript) or ``policy.npz``.
* :mod:`deploy.camera` -- frame sources and the latest-frame camera thread.
* :mod:`deploy.brick` -- NXT motor drives (direct motors, mailbox bytes, dry run).
* :mod:`deploy.fake_nxt` -- a fake nxt-python backend that records NXT direct commands.
* :mod:`deploy.overlay` -- probabilities and action drawn on the camera view.
* :mod:`deploy.keys` -- teleoperation key handling and the terminal key reader.
* :mod:`deploy.catalog` -- the crash-safe recording format (writer and reader).
* :mod:`deploy.safe_pickle` -- the restricted loader of label pickles (no code from data files).
* :mod:`deploy.shutdown` -- motors off with signals deferred, every port tried.
* :mod:`deploy.driver` -- the decision loop with its safety rules.
* :mod:`deploy.cli_common` -- option parsing/validation, opening camera and brick.
* :mod:`deploy.drive`, :mod:`deploy.record`, :mod:`deploy.convert` -- command-line tools.
* :mod:`deploy.web` -- the web view around the driver's loop (:mod:`deploy.web_control` modes,
  deadman and motor gate; :mod:`deploy.web_recorder`; :mod:`deploy.web_server`, tornado).

See ``docs/robot.md``.
"""
