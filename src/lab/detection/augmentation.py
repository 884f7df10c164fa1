"""Training-time data: the augmentations of the lab's train loader.

Registration of the COCO sets is not here: :func:`lab.datasets.register_datasets` and
:func:`lab.datasets.register_coco_split` are the one place.
"""

from __future__ import annotations

__all__ = ["build_train_augmentations"]


def build_train_augmentations(cfg) -> list:
    """Detectron-2's train augmentations (resize + horizontal flip) plus the lab's photometric
    ones: ``RandomBrightness(*cfg.STRAWBERRY.BRIGHTNESS)`` and ``RandomContrast(*cfg.STRAWBERRY.CONTRAST)``
    (each off when its range is empty)."""
    from detectron2.data import detection_utils as utils
    from detectron2.data import transforms as T

    augs = utils.build_augmentation(cfg, is_train=True)
    if len(cfg.STRAWBERRY.BRIGHTNESS) == 2:
        augs.append(T.RandomBrightness(*cfg.STRAWBERRY.BRIGHTNESS))
    if len(cfg.STRAWBERRY.CONTRAST) == 2:
        augs.append(T.RandomContrast(*cfg.STRAWBERRY.CONTRAST))
    return augs
