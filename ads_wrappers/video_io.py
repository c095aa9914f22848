"""Decoding video files into RGB ``uint8`` frames with OpenCV (for :meth:`DemoSet.from_videos`)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ads_wrappers.demo_checks import DemoValidationError


def read_video(path: Path, size: tuple[int, int] | None) -> tuple[np.ndarray, float]:
    """Decode a whole video into RGB uint8 frames ``(T, H, W, 3)``.

    :param path: video file.
    :param size: optional ``(height, width)`` to resize to.
    :return: frames and the container's frame rate (0.0 when unknown).
    """
    if not path.is_file():
        raise FileNotFoundError(f"video not found: {path}")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise DemoValidationError(
                f"OpenCV cannot open the video {path}: check the file is a video in a format your OpenCV "
                "build decodes (e.g. MJPG .avi or mp4v .mp4), or convert it with ffmpeg."
            )
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        frames = []
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            frames.append(_to_rgb(frame, size))
    finally:
        cap.release()
    if not frames:
        raise DemoValidationError(
            f"no frame could be decoded from {path}: the video is empty or corrupted; re-encode it."
        )
    return np.stack(frames), fps


def _to_rgb(frame: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2RGB)
    elif frame.shape[2] == 4:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2RGB)
    else:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
    if size is not None:
        height, width = size
        frame = cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(frame, dtype=np.uint8)
