"""Vision: image triplets, grasp regions (§4.2), ground-truth boxes (§4.3) and aspect clusters (§7.1).

Unlike the pure-torch layers, this one reads images and uses numpy and OpenCV; the
mean-shift aspect clustering is torch, batched and device-agnostic.
"""

from graspnet_affordance.vision.aspects import camera_in_object, cluster_aspects, latitude, mean_shift
from graspnet_affordance.vision.boxes import box_from_mask, box_iou, synthesize_boxes
from graspnet_affordance.vision.contact import ContactParams, extract_grasp_region, extract_regions

__all__ = ["camera_in_object", "cluster_aspects", "latitude", "mean_shift", "box_from_mask", "box_iou",
           "synthesize_boxes", "ContactParams", "extract_grasp_region", "extract_regions"]
