"""Frame sources and sinks (cameras, video files through PyAV, images), and outputs written safely.

Sources: :mod:`~stream_cari.io.sources` opens one (:mod:`~stream_cari.io.video_source`,
:mod:`~stream_cari.io.camera_source`, :mod:`~stream_cari.io.image_sources` on
:mod:`~stream_cari.io.source_base`). Sinks: :mod:`~stream_cari.io.sinks` opens one
(:mod:`~stream_cari.io.video_sink`, :mod:`~stream_cari.io.image_sinks` on
:mod:`~stream_cari.io.sink_base`; :mod:`~stream_cari.io.background_sink` writes one on a thread of
its own). :mod:`~stream_cari.io.protocols` declares what callers use of both.
"""
