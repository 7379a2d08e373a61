"""The Remote Propagator inside the frameworks users train in (docs/frameworks.md).

* `fnp.integrations.mmdet3d`: ``RemotePropagate``, an mmdetection3d data transform
  (registered in ``mmdet3d.registry.TRANSFORMS`` when mmdet3d is installed; a config
  loads it with ``custom_imports=dict(imports=['fnp.integrations.mmdet3d'])``).
* `fnp.integrations.openpcdet`: the ``fnp_remote_propagate`` entry of OpenPCDet's
  ``DATA_AUGMENTOR.AUG_CONFIG_LIST`` (`fnp.integrations.openpcdet.register`) and the
  bare ``data_dict -> data_dict`` callable behind it.
* `fnp.integrations.remote`: what both share: the bank file, the class mapping, the
  per-process random generator and the one call of `fnp.propagate`.

Importing this package imports neither torch nor any framework; the framework
modules import theirs only where they exist.
"""

from __future__ import annotations

__all__: list[str] = []
