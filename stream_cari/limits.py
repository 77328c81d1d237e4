"""The finite range of every number a user gives stream-cari, in one place.

Options (``cli``), panel settings (``controls``) and the configuration records
refuse values outside these with a message naming them, so no huge value
reaches the pipeline as an overflow, a NaN or an allocation past the machine.
The README's option table lists the same ranges.
"""

#: Largest width or height of a picture read or drawn, in pixels (8K UHD is 7680 × 4320). Checked
#: from an image's header or a video's stream before any frame is decoded or allocated.
MAX_FRAME_SIDE = 8192
#: Smallest width or height a frame can be scaled to (``bench --size``, ``--vc-size``).
MIN_SCALED_SIDE = 16
#: Most frames a job may be asked for (``--max-frames``, ``bench --frames``): over nine years at 30 fps.
MAX_FRAMES = 10**10
#: The caricature's strength B (b = 1 + 3.5 B of eq. 13–15, ``warp.caricature.STRENGTH_GAIN``): at 10 every
#: point of a face moves nearly as far as the caricature's hold lets it (``MAX_MOVE_CM``), far past any
#: recognisable caricature.
MAX_STRENGTH = 10.0
#: A per-organ multiplier of the strength.
MAX_ORGAN_WEIGHT = 10.0
#: ``--fit-depth-sigma``: the face-mesh depth's expected error, cm. Past a metre it weighs nothing;
#: below a tenth of a millimetre it would outweigh the image itself by a million.
MIN_DEPTH_SIGMA_CM = 0.01
MAX_DEPTH_SIGMA_CM = 100.0
#: The avatar turntable's swing either way, in degrees.
MAX_TURNTABLE_DEG = 180.0
#: Camera device numbers (``/dev/video0`` …).
MAX_CAMERA_INDEX = 1023
#: ``--face N``: the N-th face from the left.
MAX_FACE_INDEX = 999
#: ``live --retry N``: reopenings of a lost camera in a row, a second apart (over a day).
MAX_RETRIES = 100_000
#: The virtual camera's frame rate.
MAX_VIRTUAL_CAMERA_FPS = 240.0
#: ``batch --workers N``: clips at a time (a machine's cores, or a cluster's).
MAX_WORKERS = 4096
