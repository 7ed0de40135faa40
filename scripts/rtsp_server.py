"""A local RTSP server for the live-ingest tests: serves VIDEO at rtsp://127.0.0.1:PORT/cam
as RTP/JPEG (GStreamer's RTSP server through python3-gi, Debian's
gir1.2-gst-rtsp-server-1.0). Prints "ready" once it listens. Run with Debian's python3.

    python3 rtsp_server.py VIDEO PORT
"""
import sys, gi
gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import Gst, GstRtspServer, GLib
Gst.init(None)
video, port = sys.argv[1], sys.argv[2]
server = GstRtspServer.RTSPServer.new()
server.set_address("127.0.0.1")
server.set_service(port)
factory = GstRtspServer.RTSPMediaFactory.new()
factory.set_launch(f"( filesrc location={video} ! decodebin ! videoconvert ! jpegenc quality=85 ! rtpjpegpay name=pay0 pt=26 )")
factory.set_shared(True)
server.get_mount_points().add_factory("/cam", factory)
server.attach(None)
print("ready", flush=True)
GLib.MainLoop().run()
