"""driver_node: Kinect v2 bodies onto ``kinect/body_points`` (compact) and ``kinect/bodies`` (MarkerArray).

Each frame goes out in two formats, each only while it has a subscriber (nothing is built for
nobody): ``kinect/body_points``, the compact ``sensor_msgs/PointCloud2`` the filters read by
default (layout: kinect_ukf_ros.io.body_points), and ``kinect/bodies``, the public
``visualization_msgs/MarkerArray`` (RViz, ``ros2 bag record``, other consumers; conversions module
docstring), which costs 60-70 times more to serialise and parse. ``publish_markers:=always``
publishes the MarkerArray whether or not anyone subscribes (a recorder that must not miss the first
frames while it is discovered). A subscriber that appears gets the frames from the next one on.

``source:=kinect``
    Reads body frames through pykinect2 (Windows, Kinect for Windows SDK 2.0). Stamp of a
    frame: the node's clock at the first frame plus the sensor's relative time since then
    (100-ns ticks), so intervals are the sensor's. Wherever the sensor cannot be used (not
    Windows, no SDK, pykinect2 import fails, no sensor delivering frames within
    ``sensor_timeout_s``) the node logs ONE error line saying why and pointing to
    ``source:=replay``, and exits 1.
``source:=replay``
    Plays any file ``kinect_ukf_ros.io.read_recording`` accepts (``file``; default the
    shipped data/Ges01_wavehand.csv) at the recording's own timing scaled by ``rate``.
    Stamp of frame i: ``start + (t_i - t_0) / rate``, ``start`` being the node's clock when
    playback begins (after waiting up to ``wait_timeout_s`` for ``wait_for_subscribers``
    subscribers of kinect/bodies). With ``loop`` the recording repeats (each pass continues
    the clock, one frame period after the last frame). At the end (no loop) the node waits
    ``end_grace_s`` for subscribers to take the last frames and exits 0.
Every frame is published, also one with no body (a cloud of no point, a MarkerArray holding only
the DELETEALL marker: both carry the stamp), so downstream filters can predict through gaps.
``max_frames`` (replay) ends the replay after that many frames (with ``loop``: a long soak
from a short recording). ``kinect/driver_status`` (diagnostic_msgs/DiagnosticStatus, latched;
every ``diagnostics_period_s`` and once at the end of a replay; the merger carries it into
``/diagnostics``): frames published, how many of them went out as points and as markers, and
replay frames published more than one frame period behind their schedule (the machine cannot keep
up with ``rate``).
"""

from __future__ import annotations

import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from ..core.errors import UserError
from ..core.skeleton import FRAME_PERIOD_S
from . import conversions as conv
from . import graph
from . import param_checks as pc
from .kinect_source import KinectUnavailable, frame_from_body_frame, open_kinect
from .node_util import FRAME_QOS, LATCHED_QOS, declare, profiled, refusal, run

REPLAY_HINT = (
    "use source:=replay file:=<recording> to play a recording instead (e.g. `kinect-ukf launch --replay FILE`)"
)


class DriverNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("kinect_driver", **kwargs)
        self.done = False
        self.exit_code = 0
        source = declare(
            self,
            "source",
            "replay",
            "Where bodies come from: 'kinect' (pykinect2) or 'replay'.",
            pc.choice(*graph.SOURCES),
            read_only=True,
        )
        declare(
            self,
            "file",
            "",
            "Recording to replay (any format kinect_ukf_ros.io reads); empty: the shipped data/Ges01_wavehand.csv.",
            pc.TEXT,
            read_only=True,
        )
        declare(
            self,
            "rate",
            1.0,
            "Replay speed factor (2.0 plays twice as fast).",
            pc.number(0.001, 1000.0),
            read_only=True,
        )
        declare(self, "loop", False, "Replay: start again at the end.", pc.FLAG, read_only=True)
        declare(self, "frame_id", conv.DEFAULT_FRAME_ID, "header.frame_id of the markers and points.", pc.TEXT)
        declare(
            self,
            "publish_markers",
            "auto",
            "kinect/bodies (MarkerArray): 'auto' publishes it only while someone subscribes, 'always' "
            "whether or not (kinect/body_points is published while subscribed).",
            pc.choice("auto", "always"),
        )
        declare(
            self,
            "wait_for_subscribers",
            [""],
            "Replay: before playing, wait until each 'topic:count' has that many subscribers in the graph "
            "(e.g. 'kinect/bodies:2'); empty: do not wait.",
            pc.Spec(list, item_check=pc.subscriber_wait_item),
            read_only=True,
        )
        declare(
            self,
            "settle_s",
            0.3,
            "Replay: extra seconds after those subscribers appeared.",
            pc.number(0.0, 3600.0),
            read_only=True,
        )
        declare(
            self,
            "wait_timeout_s",
            10.0,
            "Replay: longest wait for those subscribers (s).",
            pc.number(0.0, 86400.0),
            read_only=True,
        )
        declare(
            self,
            "end_grace_s",
            1.0,
            "Replay: seconds to stay up after the last frame before exiting 0.",
            pc.number(0.0, 3600.0),
            read_only=True,
        )
        declare(
            self,
            "sensor_timeout_s",
            5.0,
            "Kinect: seconds to wait for the first body frame.",
            pc.number(0.1, 3600.0),
            read_only=True,
        )
        declare(
            self,
            "poll_period_s",
            0.005,
            "Kinect: polling period of the body stream (s).",
            pc.number(0.001, 1.0),
            read_only=True,
        )
        declare(
            self,
            "max_frames",
            0,
            "Replay: stop after this many frames (0: no limit; with loop, a long replay of a short recording).",
            pc.integer(0, 2**62),
            read_only=True,
        )
        declare(
            self,
            "diagnostics_period_s",
            1.0,
            "Period (s) of kinect/driver_status and /diagnostics.",
            pc.number(0.01, 3600.0),
            read_only=True,
        )
        self.pub = self.create_publisher(MarkerArray, graph.BODIES_TOPIC, FRAME_QOS)
        self.pub_points = self.create_publisher(PointCloud2, graph.BODY_POINTS_TOPIC, FRAME_QOS)
        self.pub_status = self.create_publisher(DiagnosticStatus, graph.DRIVER_STATUS_TOPIC, LATCHED_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, graph.DIAGNOSTICS_TOPIC, 10)
        self.add_on_set_parameters_callback(
            lambda params: SetParametersResult(successful=not (r := refusal(self, params)), reason=r or "")
        )
        self._rate_mark = (time.monotonic(), 0)  # (monotonic s, frames_published) at the last diagnostics
        self.frames_published = 0
        self.published = {"points": 0, "markers": 0}  # frames sent in each format
        self.frames_behind = 0  # replay frames published more than a frame period after they were due
        self.max_behind_s = 0.0
        self.replay_finished = False
        self.create_timer(float(self.get_parameter("diagnostics_period_s").value), self._publish_diagnostics)
        if source == "kinect":
            self._start_kinect()
        elif source == "replay":
            self._start_replay()

    def _publish_diagnostics(self) -> None:
        st = DiagnosticStatus(name=self.get_fully_qualified_name(), hardware_id="kinect_v2")
        if self.frames_behind:
            st.level = DiagnosticStatus.WARN
            st.message = f"{self.frames_behind} frames published late (up to {self.max_behind_s:.3f} s)"
        else:
            st.level, st.message = DiagnosticStatus.OK, "finished" if self.replay_finished else "ok"
        values = {
            "frames_published": self.frames_published,
            "points_published": self.published["points"],
            "markers_published": self.published["markers"],
            "frames_behind_schedule": self.frames_behind,
            "max_behind_s": f"{self.max_behind_s:.4f}",
            "finished": str(self.replay_finished).lower(),
        }
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        self.pub_status.publish(st)
        # The same on /diagnostics as '<node>: output', with the publishing rate (seen without the merger).
        now, published = time.monotonic(), self.frames_published
        rate = (published - self._rate_mark[1]) / max(now - self._rate_mark[0], 1e-3)
        self._rate_mark = (now, published)
        out = DiagnosticStatus(
            name=f"{self.get_name()}: output",
            hardware_id=st.hardware_id,
            level=st.level,
            message=st.message,
            values=list(st.values),
        )
        out.values.append(KeyValue(key="rate_hz", value=f"{rate:.2f}"))
        out.values.append(KeyValue(key="max_behind_ms", value=f"{self.max_behind_s * 1e3:.1f}"))
        arr = DiagnosticArray(status=[out])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)

    def _fail(self, message: str, code: int = 1) -> None:
        self.get_logger().error(message)
        self.done, self.exit_code = True, code

    def _publish(self, frame, stamp_ns: int, body_indices=None) -> None:
        """One frame out in each format someone subscribes to (the MarkerArray also with publish_markers:=always);
        counted as published either way."""
        stamp = conv.time_msg_from_ns(stamp_ns)
        frame_id = self.get_parameter("frame_id").value
        if self.pub_points.get_subscription_count() > 0:
            self.pub_points.publish(conv.serialized_points_from_frame(frame, stamp, frame_id, body_indices))
            self.published["points"] += 1
        if self.get_parameter("publish_markers").value == "always" or self.pub.get_subscription_count() > 0:
            self.pub.publish(conv.markers_from_frame(frame, stamp, frame_id, body_indices))
            self.published["markers"] += 1
        self.frames_published += 1

    # -- live Kinect ---------------------------------------------------------------------
    def _start_kinect(self) -> None:
        try:
            self._kinect = open_kinect()
        except KinectUnavailable as exc:
            self._fail(f"source:=kinect unavailable: {exc}; {REPLAY_HINT}")
            return
        self._kinect_t0 = None  # (ticks, ns) of the first frame
        self._kinect_started = time.monotonic()
        self.create_timer(self.get_parameter("poll_period_s").value, self._poll_kinect)
        self.get_logger().info("reading bodies from the Kinect v2")

    def _poll_kinect(self) -> None:
        if self.done:
            return
        if not self._kinect.has_new_body_frame():
            if (
                self._kinect_t0 is None
                and time.monotonic() - self._kinect_started > self.get_parameter("sensor_timeout_s").value
            ):
                self._fail(
                    "source:=kinect unavailable: no Kinect v2 sensor delivered a body frame within "
                    f"{self.get_parameter('sensor_timeout_s').value} s (is it plugged in and powered?); "
                    f"{REPLAY_HINT}"
                )
            return
        body_frame = self._kinect.get_last_body_frame()
        if body_frame is None:
            return
        ticks = int(body_frame.relative_time)
        if self._kinect_t0 is None:
            self._kinect_t0 = (ticks, self.get_clock().now().nanoseconds)
        stamp_ns = self._kinect_t0[1] + (ticks - self._kinect_t0[0]) * 100
        frame, slots = frame_from_body_frame(body_frame)
        self._publish(frame, stamp_ns, slots)

    # -- replay --------------------------------------------------------------------------
    def _start_replay(self) -> None:
        path = self.get_parameter("file").value or str(graph.default_replay_file())
        rate = float(self.get_parameter("rate").value)
        if not rate > 0:
            self._fail(f"rate must be positive, got {rate}", code=2)
            return
        try:
            from ..io import read_recording

            self._recording = read_recording(path)
        except UserError as exc:
            self._fail(f"replay: {exc}", code=2)
            return
        if not self._recording.frames:
            self._fail(f"replay: {path}: no frames", code=2)
            return
        self.get_logger().info(
            f"replaying {path}: {len(self._recording.frames)} frames, {self._recording.duration_s:.2f} s, rate {rate}"
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._replay_thread, name="replay", daemon=True)
        self._thread.start()

    def _replay_thread(self) -> None:
        """The replay, ended quietly when a stop signal shuts the context down under it (its next
        publish then fails with "context is invalid": a clean stop, not a crash)."""
        try:
            with profiled(f"{self.get_name()}.replay"):
                self._replay_loop()
        except Exception:
            if self.context.ok():
                raise

    def _replay_loop(self) -> None:
        frames = self._recording.frames
        rate = float(self.get_parameter("rate").value)
        loop = bool(self.get_parameter("loop").value)
        self._wait_for_subscribers()
        t0 = frames[0].time_s
        pass_s = (frames[-1].time_s - t0) + FRAME_PERIOD_S
        start_ns = self.get_clock().now().nanoseconds
        start_mono = time.monotonic()
        max_frames = int(self.get_parameter("max_frames").value)
        late_after = FRAME_PERIOD_S / rate
        k = 0
        while not self._stop.is_set():
            for frame in frames:
                if 0 < max_frames <= self.frames_published:
                    break
                t_rec = k * pass_s + (frame.time_s - t0)
                due = start_mono + t_rec / rate
                delay = due - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    return
                if -delay > late_after:
                    self.frames_behind += 1
                    self.max_behind_s = max(self.max_behind_s, -delay)
                self._publish(frame, start_ns + round(t_rec * 1e9 / rate))
            k += 1
            if not loop or 0 < max_frames <= self.frames_published:
                break
        self.replay_finished = True
        self._publish_diagnostics()
        self.get_logger().info(
            f"replay finished: {self.frames_published} frames published"
            + (
                f", {self.frames_behind} of them more than {late_after * 1e3:.1f} ms late "
                f"(up to {self.max_behind_s:.3f} s)"
                if self.frames_behind
                else ""
            )
        )
        if self._stop.wait(float(self.get_parameter("end_grace_s").value)):
            return
        self.done = True

    def _wait_for_subscribers(self) -> None:
        wanted = []
        for item in self.get_parameter("wait_for_subscribers").value or []:
            if item:
                topic, _, count = item.rpartition(":")
                wanted.append((self.resolve_topic_name(topic), int(count)))
        if not wanted:
            return
        deadline = time.monotonic() + float(self.get_parameter("wait_timeout_s").value)
        own = {p.topic_name: p for p in (self.pub, self.pub_points)}

        def count(topic: str) -> int:
            # Our own topics: subscriptions matched to our publisher (not just seen in the graph).
            return own[topic].get_subscription_count() if topic in own else self.count_subscribers(topic)

        while not self._stop.is_set():
            missing = [(t, c) for t, c in wanted if count(t) < c]
            if not missing:
                self._stop.wait(float(self.get_parameter("settle_s").value))
                return
            if time.monotonic() > deadline:
                self.get_logger().warning(
                    "still waiting for subscribers of "
                    + ", ".join(f"{t} ({count(t)} of {c})" for t, c in missing)
                    + "; playing anyway"
                )
                return
            time.sleep(0.02)

    def destroy_node(self) -> None:
        stop = getattr(self, "_stop", None)
        if stop is not None:
            stop.set()
            self._thread.join(timeout=2.0)
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run(DriverNode, args)


if __name__ == "__main__":
    sys.exit(main())
