"""A camera's robot mask in a recording: one rerun ``SegmentationImage`` per logged step at
``paths.robot_mask(camera)``, a child of the camera entity beside its image (same pinhole, same pixels), so the
2D view draws it over the frame and the 3D view inside the frustum.

The labels come from the schema's ``robot_mask`` entry (``schemas/v3.json``: 0 scene, 1 arm, 2 gripper). An
``AnnotationContext`` logged statically on the mask entity names them and gives their colours: scene fully
transparent (the frame shows through), arm blue, gripper orange; the image is drawn at ``OPACITY`` above the
frame and below the 2D overlay (draw order 5; the overlay's points and lines are 10..40). The stored labels
are logged as they are (uint8, row 0 = top, the stored frame's size), never resized or recoloured here.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from ..schemas import array_fields
from . import paths

COLORS = {"scene": (0, 0, 0, 0), "arm": (66, 135, 245, 255), "gripper": (255, 140, 0, 255)}  # RGBA per label name
OPACITY = 0.5
DRAW_ORDER = 5.0


def annotation_context() -> rr.AnnotationContext:
    """The robot_mask labels of the schema as rerun classes: id = label value, its name and colour."""
    labels = array_fields("camera")["robot_mask"].labels
    return rr.AnnotationContext(
        [rr.AnnotationInfo(id=v, label=name, color=COLORS.get(name, (255, 0, 255, 255))) for v, name in labels.items()]
    )


def log_robot_mask(rec: rr.RecordingStream, cam, steps: np.ndarray, idx: list) -> bool:
    """Log the robot mask of camera view ``cam`` at ``steps`` (the time columns ``idx``); False (nothing
    logged) where the camera records none."""
    masks = cam.robot_mask
    if masks is None:
        return False
    path = paths.robot_mask(cam.name)
    rec.log(path, annotation_context(), static=True)
    fmt = rr.components.ImageFormat(width=int(cam.width), height=int(cam.height), channel_datatype="U8")
    rec.log(path, rr.SegmentationImage.from_fields(format=fmt, opacity=OPACITY, draw_order=DRAW_ORDER), static=True)
    rows = np.ascontiguousarray(masks[steps], dtype=np.uint8).reshape(len(steps), -1)
    rec.send_columns(path, idx, rr.SegmentationImage.columns(buffer=rows))
    return True
