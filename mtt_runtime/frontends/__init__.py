"""Front ends of the tracker: the `mtt-run` command, frame sources and writers, and an
OpenCV-style adapter for apps that already speak `cv2.Tracker`."""
