"""Training the project's networks: ``depth`` (the depth network), ``resim`` (G, D, H and the
regression baselines), and ``common``, the scaffolding both use (device, checkpoints, loss log, card).

Above the stages, beside ``synth`` and ``evaluate``, which it reuses: no stage, nor ``synth``
nor ``evaluate``, imports this package, and a shot never loads it.
"""
