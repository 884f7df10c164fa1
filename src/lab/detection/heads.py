"""The lab's Detectron-2 heads, registered on demand (:func:`register_heads`), so importing the
package needs no detectron2:

- ``StrawberryRes5ROIHeads``: Detectron-2's zoo has no C4 key-point model; the X101 backbone (P1)
  uses Detectron-2's C4 box + mask heads plus a key-point head pooled from the res4 feature map;
- ``StrawberryKRCNNHead``: Detectron-2's ``KRCNNConvDeconvUpsampleHead`` whose heat-maps are made
  contiguous, so that ``keypoint_rcnn_loss`` (a ``.view``) works on a ``channels_last`` model.
"""

from __future__ import annotations

__all__ = ["register_heads"]


def register_heads() -> None:
    """Register ``StrawberryKRCNNHead`` and ``StrawberryRes5ROIHeads`` (idempotent)."""
    _register_keypoint_head()
    _register_c4_heads()


def _register_keypoint_head() -> None:
    from detectron2.modeling.roi_heads.keypoint_head import ROI_KEYPOINT_HEAD_REGISTRY, KRCNNConvDeconvUpsampleHead

    if "StrawberryKRCNNHead" in ROI_KEYPOINT_HEAD_REGISTRY:
        return

    @ROI_KEYPOINT_HEAD_REGISTRY.register()
    class StrawberryKRCNNHead(KRCNNConvDeconvUpsampleHead):
        """``KRCNNConvDeconvUpsampleHead`` with contiguous heat-maps (channels_last safe)."""

        def layers(self, x):
            return super().layers(x).contiguous()


def _register_c4_heads() -> None:
    import torch
    from detectron2.config import configurable
    from detectron2.layers import ShapeSpec
    from detectron2.modeling import ROI_HEADS_REGISTRY
    from detectron2.modeling.poolers import ROIPooler
    from detectron2.modeling.roi_heads.keypoint_head import build_keypoint_head
    from detectron2.modeling.roi_heads.roi_heads import (
        Res5ROIHeads,
        select_foreground_proposals,
        select_proposals_with_visible_keypoints,
    )

    if "StrawberryRes5ROIHeads" in ROI_HEADS_REGISTRY:
        return

    @ROI_HEADS_REGISTRY.register()
    class StrawberryRes5ROIHeads(Res5ROIHeads):
        """Res5ROIHeads + a key-point head (the zoo's C4 heads have none)."""

        @configurable
        def __init__(self, *, keypoint_pooler=None, keypoint_head=None, **kwargs):
            super().__init__(**kwargs)
            self.keypoint_on = keypoint_head is not None
            if self.keypoint_on:
                self.keypoint_pooler = keypoint_pooler
                self.keypoint_head = keypoint_head

        @classmethod
        def from_config(cls, cfg, input_shape):
            plain = cfg.clone()
            plain.defrost()
            plain.MODEL.KEYPOINT_ON = False  # Res5ROIHeads asserts there is no key-point head
            ret = super().from_config(plain, input_shape)
            if cfg.MODEL.KEYPOINT_ON:
                feat = cfg.MODEL.ROI_HEADS.IN_FEATURES[0]
                res = cfg.MODEL.ROI_KEYPOINT_HEAD.POOLER_RESOLUTION
                ret["keypoint_pooler"] = ROIPooler(
                    output_size=res,
                    scales=(1.0 / input_shape[feat].stride,),
                    sampling_ratio=cfg.MODEL.ROI_KEYPOINT_HEAD.POOLER_SAMPLING_RATIO,
                    pooler_type=cfg.MODEL.ROI_KEYPOINT_HEAD.POOLER_TYPE,
                )
                ret["keypoint_head"] = build_keypoint_head(
                    cfg, ShapeSpec(channels=input_shape[feat].channels, height=res, width=res)
                )
            return ret

        def _keypoints(self, features, instances):
            feats = [features[f] for f in self.in_features]
            if self.training:
                instances, _ = select_foreground_proposals(instances, self.num_classes)
                instances = select_proposals_with_visible_keypoints(instances)
                boxes = [x.proposal_boxes for x in instances]
            else:
                boxes = [x.pred_boxes for x in instances]
            return self.keypoint_head(self.keypoint_pooler(feats, boxes), instances)

        def forward(self, images, features, proposals, targets=None):
            if not self.training:
                return super().forward(images, features, proposals, targets)
            sampled = self.label_and_sample_proposals(proposals, targets)
            # the parent's training logic, keeping the sampled proposals for the key-point head
            boxes = [x.proposal_boxes for x in sampled]
            box_features = self._shared_roi_transform([features[f] for f in self.in_features], boxes)
            predictions = self.box_predictor(box_features.mean(dim=[2, 3]))
            losses = self.box_predictor.losses(predictions, sampled)
            if self.mask_on:
                fg, fg_masks = select_foreground_proposals(sampled, self.num_classes)
                losses.update(self.mask_head(box_features[torch.cat(fg_masks, dim=0)], fg))
            if self.keypoint_on:
                losses.update(self._keypoints(features, sampled))
            return [], losses

        def forward_with_given_boxes(self, features, instances):
            instances = super().forward_with_given_boxes(features, instances)
            if self.keypoint_on:
                instances = self._keypoints(features, instances)
            return instances
