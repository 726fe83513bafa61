"""Eye-to-hand calibration files: the rigid transform from the colour camera's optical frame
(where every cloud and pick lies) to the robot base.

Read from what calibration tools write: a 4x4 or 3x4 matrix (JSON or ``.npy``), a ROS transform
with a quaternion (JSON), the YAML of easy_handeye (ROS 1) and easy_handeye2 (ROS 2), the launch
file of MoveIt's hand-eye calibration ("Save camera pose": a ``static_transform_publisher``, ROS
1's XML or MoveIt 2's Python, read and never run), what ``ros2 topic echo /tf_static``
(``rostopic echo``) prints, whose chain of transforms is composed up to the colour optical
frame, or what ``tf2_echo BASE CAMERA`` (ROS 1: ``tf_echo``) prints.
A file that names its frames is checked against the clouds' frame: a calibration of
``camera_link`` or of the depth camera put the cup 15 mm or a quarter turn off, so it is
refused.
"""

from __future__ import annotations

import ast
import json
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from apple_cli.errors import AppleSuctionError, one_line
from apple_cli.inputkind import stage_file_note

MAX_CAMERA_TO_BASE_M = 20.0  # no work cell's camera is farther from its robot's base
MAX_FILE_BYTES = 1 << 20  # a calibration is a few hundred bytes; anything larger is not one
YAML_SUFFIXES = (".yaml", ".yml", ".calib")  # .calib: easy_handeye2's saved calibrations
# launch files: MoveIt's hand-eye calibration saves ROS 1's .launch and MoveIt 2's .launch.py;
# ROS 2 also writes XML launch files, .launch.xml
LAUNCH_SUFFIXES = (".launch", ".xml", ".py")
CALIBRATION_SUFFIXES = (".json", ".npy", ".txt") + YAML_SUFFIXES + LAUNCH_SUFFIXES  # .txt: tf2_echo's printout
STATIC_PUBLISHER = "static_transform_publisher"
# static_transform_publisher's flags (ROS 2 from Humble on), each to its part of the transform
PUBLISHER_FLAGS = {"--x": "x", "--y": "y", "--z": "z", "--qx": "qx", "--qy": "qy", "--qz": "qz", "--qw": "qw",
                   "--roll": "roll", "--pitch": "pitch", "--yaw": "yaw",
                   "--frame-id": "frame", "--child-frame-id": "child"}
# a launch argument's value in ROS 1 ($(arg NAME)) and ROS 2 ($(var NAME)) launch files
LAUNCH_ARG = re.compile(r"\$\((?:arg|var)\s+([^\s()]+)\s*\)")
EYE_IN_HAND = ("an eye-in-hand calibration (the camera rides on the arm): its transform is to the gripper, not the "
               "base; look up the camera's pose at each pick's stamp_ns instead")
# what tf2_echo (ROS 2) and tf_echo (ROS 1) print each time they look the transform up; newer
# tf2_echo versions add "(xyzw)" after "Quaternion", RPY lines and the matrix
TF_ECHO_TRANSLATION = re.compile(r"Translation:\s*\[([^\]]*)\]")
TF_ECHO_QUATERNION = re.compile(r"in Quaternion[^\[\n]*\[([^\]]*)\]")
# the frames, where the printout keeps them: the command line, or tf2_echo's "Waiting for
# transform BASE ->  CAMERA: ..." while the tree was not yet complete
TF_ECHO_FRAMES = (re.compile(r"\btf2?_echo\s+([^\s\-][^\s]*)\s+([^\s\-][^\s]*)"),
                  re.compile(r"Waiting for transform\s+(\S+)\s+->\s+([^\s:]+)"))
TF_ECHO_STEADY_M = 0.001  # an eye-to-hand camera stays put: lookups that differ more moved it
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")


class HandEyeError(AppleSuctionError):
    """A calibration file that cannot be read, or not the eye-to-hand transform the clouds need."""


class NoRecordedTf(HandEyeError):
    """A recording without ``/tf_static``: it says nothing of where its camera is."""


@dataclass(frozen=True)
class HandEye:
    """An eye-to-hand calibration.

    Attributes:
        matrix: 4x4 rigid transform, ``p_base = matrix @ p_camera`` (metres).
        base_frame: the robot base's tf name, when the file gives one.
        camera_frame: the camera frame's tf name, when the file gives one (always an optical
            frame of the colour camera: others are refused).
        form: which of the forms the file held: ``"matrix"``, ``"transform"`` (a translation
            and a quaternion), ``"easy_handeye"`` (a file of easy_handeye or easy_handeye2),
            ``"tf"`` (tf messages, their chain composed), ``"tf_echo"`` (what tf2_echo prints)
            or ``"launch"`` (a launch file's static_transform_publisher, as MoveIt's hand-eye
            calibration saves it).
        moving: for a recording whose tf moves the camera (on the arm): its pose at each
            stamp, and ``matrix`` is None.
    """

    matrix: np.ndarray | None
    base_frame: str | None = None
    camera_frame: str | None = None
    form: str = "matrix"
    moving: "MovingCamera | None" = None


@dataclass(frozen=True)
class MovingCamera:
    """The camera's pose in the base frame over a recording whose tf moves it (the camera on the
    arm: ``/tf`` carries the arm's links, ``/tf_static`` the camera's mount).

    Attributes:
        recording: the recording's name, as its clouds' ``source`` gives it.
        chain: from the camera frame up to the base, each transform as ``(parent, child,
            samples)``: ``samples`` is a 4x4 for a fixed one, else ``(stamps_ns (K,),
            translations (K, 3), quaternions xyzw (K, 4))`` in time order.
    """

    recording: str
    chain: tuple

    def span_ns(self) -> tuple[int, int]:
        """From when to when every moving transform of the chain was recorded.

        Returns:
            ``(first, last)`` stamps (ns) of the span they all cover.
        """
        moving = [samples[0] for _, _, samples in self.chain if not isinstance(samples, np.ndarray)]
        return int(max(s[0] for s in moving)), int(min(s[-1] for s in moving))

    def matrix_at(self, stamp_ns: int) -> np.ndarray:
        """The 4x4 camera-to-base transform at ``stamp_ns``, each moving transform interpolated
        between the samples around it (linear translation, spherical rotation), as tf2 does.

        Args:
            stamp_ns: the time (ns), e.g. a frame's colour stamp.

        Returns:
            (4, 4) camera optical frame to base.

        Raises:
            HandEyeError: a moving transform recorded only before or only after ``stamp_ns``.
        """
        from scipy.spatial.transform import Rotation, Slerp

        matrix = np.eye(4)
        for parent, child, samples in self.chain:
            if isinstance(samples, np.ndarray):
                step = samples
            else:
                stamps, ts, qs = samples
                if not stamps[0] <= stamp_ns <= stamps[-1]:
                    gap = (stamps[0] - stamp_ns if stamp_ns < stamps[0] else stamp_ns - stamps[-1]) / 1e6
                    raise HandEyeError(f"{self.recording}: no tf from {parent!r} to {child!r} at {stamp_ns} ns, "
                                       f"{gap:.1f} ms {'before' if stamp_ns < stamps[0] else 'after'} what was "
                                       f"recorded ({stamps[0]} to {stamps[-1]} ns)")
                if len(stamps) == 1:
                    step = _matrix(ts[0], qs[0])
                else:
                    i = min(int(np.searchsorted(stamps, stamp_ns, side="right")) - 1, len(stamps) - 2)
                    f = (stamp_ns - stamps[i]) / float(stamps[i + 1] - stamps[i])
                    q = Slerp([0.0, 1.0], Rotation.from_quat(qs[i:i + 2]))(f).as_quat()
                    step = _matrix((1 - f) * ts[i] + f * ts[i + 1], q)
            matrix = step @ matrix
        return matrix


def _translation_and_quaternion(data: dict) -> np.ndarray:
    """A 4x4 from a translation and a quaternion (:func:`_vector_and_quaternion`)."""
    return _matrix(*_vector_and_quaternion(data))


def _vector_and_quaternion(data: dict) -> tuple[np.ndarray, np.ndarray]:
    """The translation (3,) and unit quaternion x, y, z, w (4,) of a transform in the forms tools
    write: ROS style (``{"translation": {"x", "y", "z"}, "rotation": {"x", "y", "z", "w"}}``), as
    lists (``"translation": [x, y, z], "rotation_xyzw": [...]``) or flat, as easy_handeye stores
    it (``{"x", "y", "z", "qx", "qy", "qz", "qw"}``)."""
    def vector(value, keys):
        return [value[k] for k in keys] if isinstance(value, dict) else list(value)

    if not isinstance(data, dict) or not {"qw", "translation"} & set(data):
        has = (f"it has only {', '.join(map(str, data))}" if data and isinstance(data, dict) else
               "it is empty" if not data else f"it is a {type(data).__name__}")
        raise ValueError(f"the transform needs translation and rotation, or x, y, z, qx, qy, qz, qw: {has}")
    if "qw" in data:
        t, q = [data[k] for k in "xyz"], [data[k] for k in ("qx", "qy", "qz", "qw")]
    elif not {"rotation", "rotation_xyzw"} & set(data):
        raise ValueError("a translation without a rotation (rotation or rotation_xyzw)")
    else:
        t = vector(data["translation"], "xyz")
        q = vector(data["rotation"], "xyzw") if "rotation" in data else data["rotation_xyzw"]
    t, q = np.asarray(t, dtype=float), np.asarray(q, dtype=float)
    if t.shape != (3,) or q.shape != (4,) or not np.isfinite(q).all() or not 0.99 < np.linalg.norm(q) < 1.01:
        raise ValueError("the translation needs 3 values and the rotation a unit quaternion x, y, z, w")
    return t, q / np.linalg.norm(q)


def _frame_name(value, what: str) -> str | None:
    """A tf frame name as a calibration stores it (ROS 1 names may carry a leading slash, which
    tf2 refuses), or None when it names none.

    Raises:
        HandEyeError: a name that tf2 cannot take (:func:`~apple_cli.export.require_frame_id`).
    """
    from apple_cli.export import require_frame_id

    if value is None or value == "":
        return None
    return require_frame_id(value.lstrip("/") if isinstance(value, str) else value, what, HandEyeError)


def _tf_chain(messages: list, moving: list = (), recording: str = "", base_frame: str | None = None) -> HandEye:
    """The transform from the colour optical frame up to the root of the tf tree that
    ``messages`` (tf2_msgs/TFMessage documents, as ``ros2 topic echo /tf_static`` prints them,
    one per publisher: the robot's ``base_link -> camera_link`` and the camera driver's
    ``camera_link -> ... -> camera_color_optical_frame``) hold, composed.

    Args:
        messages: the fixed transforms (``/tf_static``).
        moving: transforms with their stamps (``/tf``, the arm's links), as the same documents
            with each header's ``stamp_ns``.
        recording: the name of the recording they come from (for a moving camera).
        base_frame: compose up to this frame of the chain (None: the tree's root).

    Returns:
        :class:`HandEye` of form ``tf``; with a :class:`MovingCamera` when a transform of
        ``moving`` lies on the chain.

    Raises:
        HandEyeError: no colour optical frame among them, or several; a frame with two parents;
            a chain that loops; a ``base_frame`` that is not on the chain.
        ValueError, KeyError, TypeError: a transform with missing or malformed values.
    """
    edges: dict[str, tuple[str, list]] = {}  # child -> (parent, [(stamp_ns or None, t, q)])
    for stamped_ones, group in ((False, messages), (True, moving)):
        for message in group:
            for stamped in message["transforms"]:
                parent = _frame_name(stamped["header"]["frame_id"], "parent")
                child = _frame_name(stamped["child_frame_id"], "child")
                if child in edges and edges[child][0] != parent:
                    raise HandEyeError(f"the tf frame {child!r} has two parents, {edges[child][0]!r} and {parent!r}")
                stamp = int(stamped["header"]["stamp_ns"]) if stamped_ones else None
                edges.setdefault(child, (parent, []))[1].append((stamp, *_vector_and_quaternion(stamped["transform"])))
    cameras = sorted(c for c in edges if camera_frame_problem(c) is None)
    if len(cameras) != 1:
        listed = ", ".join(sorted(edges)) or "none"
        raise HandEyeError(f"tf messages with {'several colour optical frames' if cameras else 'no colour optical frame'}"
                           f" (child frames: {listed}): the clouds are in one camera's; keep its transforms only")
    frame, chain, seen = cameras[0], [], set()
    while frame in edges and frame != base_frame:
        if frame in seen:
            raise HandEyeError(f"the tf transforms loop through {frame!r}")
        seen.add(frame)
        parent, samples = edges[frame]
        fixed = [s for s in samples if s[0] is None]  # /tf_static is the word on a fixed transform
        if fixed:
            chain.append((parent, frame, _matrix(*fixed[-1][1:])))
        else:
            by_stamp = dict((s[0], s) for s in sorted(samples, key=lambda s: s[0]))  # one sample a stamp
            stamps = np.array(sorted(by_stamp), dtype=np.int64)
            chain.append((parent, frame, (stamps, np.array([by_stamp[k][1] for k in stamps]),
                                          np.array([by_stamp[k][2] for k in stamps]))))
        frame = parent
    if base_frame is not None and frame != base_frame:
        path = " -> ".join([cameras[0]] + [parent for parent, _, _ in chain])
        raise HandEyeError(f"the base frame {base_frame!r} is not on the tf chain from the camera ({path})")
    camera = MovingCamera(recording, tuple(chain))
    if all(isinstance(samples, np.ndarray) for _, _, samples in chain):  # fixed: its pose at any stamp
        return HandEye(camera.matrix_at(0), frame, cameras[0], "tf")
    return HandEye(None, frame, cameras[0], "tf", camera)


def _matrix(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The 4x4 of a translation and a unit quaternion x, y, z, w."""
    from apple_cli.camera import quaternion_to_rotation

    m = np.eye(4)
    m[:3, :3], m[:3, 3] = quaternion_to_rotation(q), t
    return m


def _parse(data, base_frame: str | None = None) -> HandEye:
    """A :class:`HandEye` from a parsed file (see the module's docstring for the forms).

    Raises:
        HandEyeError: an eye-in-hand calibration (the camera rides on the arm); an object with
            none of the forms' keys.
        ValueError, KeyError, TypeError: a form with missing or malformed values.
    """
    if data is None:
        raise ValueError("the file holds nothing")
    if isinstance(data, list) and data and all(isinstance(d, dict) and "transforms" in d for d in data):
        return _tf_chain(data, base_frame=base_frame)  # several YAML documents, one per tf publisher
    if isinstance(data, dict) and isinstance(data.get("transforms"), list):
        return _tf_chain([data], base_frame=base_frame)
    if isinstance(data, dict) and isinstance(data.get("launch"), list):  # a ROS 2 YAML launch file
        return _launch_calibration(_yaml_launch_publishers(data["launch"]), base_frame)
    if isinstance(data, list) and any(isinstance(d, dict) for d in data):
        raise HandEyeError(f"{len(data)} YAML documents, not one calibration (only tf messages, as "
                           f"`ros2 topic echo /tf_static` prints them, may come several to a file)")
    if not isinstance(data, dict):
        return HandEye(np.asarray(data, dtype=float))
    if "matrix" in data:
        return HandEye(np.asarray(data["matrix"], dtype=float))
    params = data.get("parameters")
    if not isinstance(params, dict) and "transformation" in data:
        params = data  # the same keys side by side, as `rosparam dump` writes easy_handeye's namespace
    if isinstance(params, dict):  # easy_handeye: parameters + transformation (ROS 1) or transform (ROS 2)
        if params.get("eye_on_hand") is True or params.get("calibration_type") == "eye_in_hand":
            raise HandEyeError(EYE_IN_HAND)
        return HandEye(_translation_and_quaternion(data.get("transformation", data.get("transform"))),
                       _frame_name(params.get("robot_base_frame"), "base"),
                       _frame_name(params.get("tracking_base_frame"), "camera"), "easy_handeye")
    body = data.get("transform", data)
    if not isinstance(body, dict) or not ({"translation", "qw"} & set(body)):
        keys = ", ".join(map(str, list(body if isinstance(body, dict) else data)[:6]))
        raise HandEyeError(f"not a calibration: no 4x4 matrix, translation with a quaternion or easy_handeye "
                           f"parameters, only {keys}")
    header = data.get("header")  # a TransformStamped: the parent is the base, the child the camera
    base = _frame_name(header.get("frame_id"), "base") if isinstance(header, dict) else None
    return HandEye(_translation_and_quaternion(body), base, _frame_name(data.get("child_frame_id"), "camera"),
                   "transform")


def _number(value: str, what: str) -> float:
    """A static_transform_publisher argument as a number.

    Raises:
        ValueError: a word that is not one, such as a launch substitution (``$(arg x)``).
    """
    try:
        number = float(value)
    except ValueError:
        hint = ": a launch substitution, which only launching the file resolves; write the number in" \
            if "$(" in value else ""
        raise ValueError(f"static_transform_publisher's {what} {value!r} is not a number{hint}") from None
    if not np.isfinite(number):
        raise ValueError(f"static_transform_publisher's {what} is {value}")
    return number


def publisher_transform(args: list[str]) -> tuple[str, str, np.ndarray, np.ndarray]:
    """The transform that ``static_transform_publisher`` with these arguments publishes.

    Its forms: ROS 2's flags (``--x 0.4 --y 0 --z 0.9 --qx ... --qw 1 --frame-id base
    --child-frame-id camera_color_optical_frame``, or ``--roll --pitch --yaw``; a part left out
    is 0, the rotation none), and the positional forms of ROS 1 and ROS 2, ``x y z qx qy qz qw
    frame child`` and ``x y z yaw pitch roll frame child`` (ROS 1 tf's own publisher adds a
    period in ms, ignored). Roll, pitch and yaw turn about the fixed x, y and z axes in that
    order, as tf2's ``setRPY``.

    Args:
        args: the arguments, one word each (what follows ``--ros-args`` is left out).

    Returns:
        ``(parent, child, translation (3,), quaternion xyzw (4,))``: the child frame's pose in
        the parent frame, ``p_parent = R p_child + t``.

    Raises:
        ValueError: none of the forms; a value that is not a number; a quaternion and roll,
            pitch or yaw both; a quaternion that is not a unit one.
    """
    args = list(args[:args.index("--ros-args")] if "--ros-args" in args else args)
    flagged = any(a.startswith("--") for a in args)
    parent, child, t, rotation = _flagged_transform(args) if flagged else _positional_transform(args)
    t, q = _vector_and_quaternion({"translation": t, "rotation_xyzw": list(rotation)})
    return _frame_name(parent, "parent"), _frame_name(child, "child"), t, q


def _rpy_quaternion(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """tf2's ``setRPY``: about the fixed x, y and z axes in turn, as a quaternion x, y, z, w."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", [roll, pitch, yaw]).as_quat()


def _flagged_transform(args: list[str]) -> tuple[str, str, list, list]:
    """``(parent, child, translation, quaternion xyzw)`` of ROS 2's flags
    (:func:`publisher_transform`)."""
    given = {}
    words = iter(args)
    for flag in words:
        if flag not in PUBLISHER_FLAGS:
            raise ValueError(f"static_transform_publisher has no argument {flag!r} "
                             f"(it takes {', '.join(PUBLISHER_FLAGS)})")
        value = next(words, None)
        if value is None:
            raise ValueError(f"static_transform_publisher's {flag} without its value")
        given[PUBLISHER_FLAGS[flag]] = value
    if "frame" not in given or "child" not in given:
        raise ValueError("static_transform_publisher without --frame-id and --child-frame-id")
    parts = {k: _number(v, k) for k, v in given.items() if k not in ("frame", "child")}
    quaternion, rpy = {"qx", "qy", "qz", "qw"} & set(parts), {"roll", "pitch", "yaw"} & set(parts)
    if quaternion and rpy:
        raise ValueError("static_transform_publisher given both a quaternion and roll, pitch or yaw")
    t = [parts.get(k, 0.0) for k in "xyz"]
    q = (_rpy_quaternion(*(parts.get(k, 0.0) for k in ("roll", "pitch", "yaw"))) if rpy else
         [parts.get(k, 0.0) for k in ("qx", "qy", "qz")] + [parts.get("qw", 1.0)])
    return given["frame"], given["child"], t, q


def _positional_transform(args: list[str]) -> tuple[str, str, list, list]:
    """``(parent, child, translation, quaternion xyzw)`` of the positional forms, ``x y z qx qy
    qz qw frame child`` or ``x y z yaw pitch roll frame child`` (:func:`publisher_transform`)."""
    numbers = 0
    while numbers < len(args) and re.fullmatch(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?", args[numbers]):
        numbers += 1
    frames = args[numbers:]
    if len(frames) == 3 and re.fullmatch(r"\d+(\.\d*)?", frames[2]):
        frames = frames[:2]  # ROS 1 tf's period in ms
    if numbers not in (6, 7) or len(frames) != 2:
        raise ValueError(f"static_transform_publisher's arguments {' '.join(args)!r} are none of its forms "
                         f"(x y z qx qy qz qw frame child, x y z yaw pitch roll frame child, or --x ... "
                         f"--frame-id ... --child-frame-id ...)")
    values = [_number(v, "value") for v in args[:numbers]]
    yaw, pitch, roll = values[3:6]
    return frames[0], frames[1], values[:3], values[3:7] if numbers == 7 else _rpy_quaternion(roll, pitch, yaw)


def _python_launch_publishers(text: str) -> list[list[str]]:
    """The arguments of each ``static_transform_publisher`` node of a ROS 2 Python launch file
    (``Node(executable="static_transform_publisher", arguments=[...])``), from its syntax tree:
    nothing in it is run.

    Raises:
        ValueError: not Python; arguments that only launching the file gives.
    """
    try:
        tree = ast.parse(text)
    except SyntaxError as exc:
        raise ValueError(f"not a Python launch file (a syntax error on line {exc.lineno})") from None
    found = []
    for call in (n for n in ast.walk(tree) if isinstance(n, ast.Call)):
        keywords = {k.arg: k.value for k in call.keywords if k.arg}
        executable = keywords.get("executable", keywords.get("node_executable"))  # Dashing's name
        if not (isinstance(executable, ast.Constant) and executable.value == STATIC_PUBLISHER):
            continue
        try:
            args = ast.literal_eval(keywords["arguments"]) if "arguments" in keywords else []
        except ValueError:
            raise ValueError(f"the {STATIC_PUBLISHER} node's arguments (line {call.lineno}) are not plain "
                             f"words but launch substitutions, which only launching the file resolves; "
                             f"write the numbers in") from None
        if not isinstance(args, (list, tuple)) or not all(isinstance(a, str) for a in args):
            raise ValueError(f"the {STATIC_PUBLISHER} node's arguments (line {call.lineno}) are not a list of "
                             f"strings")
        found.append(list(args))
    return found


def _xml_launch_publishers(text: str) -> list[list[str]]:
    """The arguments of each ``static_transform_publisher`` node of a ROS 1 or ROS 2 XML launch
    file (``<node ... type|exec="static_transform_publisher" args="..."/>``).

    Raises:
        ValueError: not XML; arguments that only launching the file gives.
    """
    import xml.etree.ElementTree as ElementTree

    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as exc:
        raise ValueError(f"not a launch file's XML ({exc})") from None
    defaults = {arg.get("name"): arg.get("value", arg.get("default")) for arg in root.iter("arg")}
    return [_publisher_words(node.get("args", ""), defaults) for node in root.iter("node")
            if (node.get("type") or node.get("exec")) == STATIC_PUBLISHER]


def _yaml_launch_publishers(entries) -> list[list[str]]:
    """The arguments of each ``static_transform_publisher`` node of a ROS 2 YAML launch file's
    ``launch:`` list, in groups too (``{"node": {"pkg", "exec", "args"}}``).

    Raises:
        ValueError: arguments that only launching the file gives.
    """
    items = []
    pending = [entries]
    while pending:  # depth first, in the file's order
        item = pending.pop()
        if isinstance(item, list):
            pending.extend(reversed(item))
        elif isinstance(item, dict):
            items.append(item)
            pending.extend(reversed(list(item.values())))
    defaults = {arg.get("name"): arg.get("default") for item in items if isinstance(arg := item.get("arg"), dict)}
    return [_publisher_words(node.get("args", ""), defaults) for item in items
            if isinstance(node := item.get("node"), dict) and node.get("exec", node.get("type")) == STATIC_PUBLISHER]


def _publisher_words(args, defaults: dict) -> list[str]:
    """A launch file's ``args`` (one string, or a list of words) as words, its ``$(arg NAME)``
    (ROS 1) and ``$(var NAME)`` (ROS 2) the defaults the file declares for them, as launching it
    without arguments gives.

    Args:
        args: the node's ``args``.
        defaults: each declared argument's value or default (None: none declared).

    Raises:
        ValueError: launch substitutions left among them (an argument without a default, or
            any other ``$(...)``).
    """
    def declared(match):
        value = defaults.get(match.group(1))
        return match.group(0) if value is None or value == "" else str(value)

    if isinstance(args, str):
        args = LAUNCH_ARG.sub(declared, args)
    words = args.split() if isinstance(args, str) else [str(a) for a in args] if isinstance(args, list) else None
    if words is None:
        raise ValueError(f"the {STATIC_PUBLISHER} node's args are a {type(args).__name__}, not words")
    if any("$(" in w for w in words):
        unset = LAUNCH_ARG.search(" ".join(words))
        why = f" ({unset.group(0)} has no default in the file)" if unset else ""
        raise ValueError(f"the {STATIC_PUBLISHER} node's args {' '.join(words)!r} hold launch substitutions{why}, "
                         f"which only launching the file resolves; write the numbers in")
    return words


def _parse_launch(text: str, python: bool, base_frame: str | None = None) -> HandEye:
    """A :class:`HandEye` from an XML or Python launch file's ``static_transform_publisher``
    nodes (:func:`_launch_calibration`).

    Raises:
        HandEyeError: as :func:`_launch_calibration`; an eye-in-hand calibration (MoveIt 2
            heads its file ``EYE-IN-HAND``).
        ValueError: see :func:`_python_launch_publishers`, :func:`_xml_launch_publishers` and
            :func:`publisher_transform`.
    """
    if re.search(r"\bEYE-IN-HAND\b", text):
        raise HandEyeError(EYE_IN_HAND)
    publishers = _python_launch_publishers(text) if python else _xml_launch_publishers(text)
    return _launch_calibration(publishers, base_frame)


def _launch_calibration(arguments: list[list[str]], base_frame: str | None = None) -> HandEye:
    """A :class:`HandEye` from the arguments of a launch file's ``static_transform_publisher``
    nodes: one gives the transform, several are composed as tf would (:func:`_tf_chain`).

    Raises:
        HandEyeError: no node; several whose chain does not reach a colour optical frame.
        ValueError: see :func:`publisher_transform`.
    """
    publishers = [publisher_transform(args) for args in arguments]
    if not publishers:
        raise HandEyeError(f"a launch file without a {STATIC_PUBLISHER} node (what MoveIt's hand-eye calibration "
                           f"saves), so without a transform")
    if len(publishers) == 1:
        parent, child, t, q = publishers[0]
        return HandEye(_matrix(t, q), parent, child, "launch")
    messages = [{"transforms": [{"header": {"frame_id": parent}, "child_frame_id": child,
                                 "transform": {"translation": list(t), "rotation_xyzw": list(q)}}]}
                for parent, child, t, q in publishers]
    return replace(_tf_chain(messages, base_frame=base_frame), form="launch")


def is_tf_echo(text: str) -> bool:
    """Whether a text is what ``tf2_echo`` or ``tf_echo`` prints.

    Args:
        text: the file's text.

    Returns:
        True for a translation and a quaternion after ``At time``, or its ``Failure at`` ...
        ``Exception thrown`` where lookups failed.
    """
    looked_up = "At time" in text and bool(TF_ECHO_TRANSLATION.search(text) and TF_ECHO_QUATERNION.search(text))
    return looked_up or ("Failure at" in text and "Exception thrown" in text)


def _parse_tf_echo(text: str) -> HandEye:
    """A :class:`HandEye` from what ``tf2_echo BASE CAMERA`` prints: the pose of ``CAMERA`` in
    ``BASE``, looked up once a second; the last lookup is taken. Its frames are named where the
    printout keeps them (the command line copied with it, or a ``Waiting for transform`` line).

    Raises:
        HandEyeError: no lookup that succeeded (what tf said of the first that failed); lookups
            that differ by more than ``TF_ECHO_STEADY_M`` or a tenth of a degree (the camera
            moved: an eye-in-hand camera, or a calibration being redone).
        ValueError: a lookup whose translation or quaternion does not read as numbers.
    """
    samples = []
    for block in text.split("At time")[1:]:
        t, q = TF_ECHO_TRANSLATION.search(block), TF_ECHO_QUATERNION.search(block)
        if t is None or q is None:  # "Failure at ...": the lookup failed this time
            continue
        try:
            samples.append(([float(v) for v in t.group(1).split(",")], [float(v) for v in q.group(1).split(",")]))
        except ValueError:
            raise ValueError(f"a tf echo lookup that does not read as numbers: [{t.group(1)}], "
                             f"[{q.group(1)}]") from None
    if not samples:
        said = re.search(r"Exception thrown:\s*([^\n]*)", text)
        raise HandEyeError("a tf echo printout without one complete lookup (a translation and a quaternion)"
                           + (f"; tf said: {said.group(1).strip()}" if said else ""))
    from apple_cli.camera import transform_difference

    poses = [_matrix(*_vector_and_quaternion({"translation": t, "rotation_xyzw": q})) for t, q in samples]
    shift, turn = np.max([transform_difference(m, poses[-1]) for m in poses], axis=0)
    if shift > TF_ECHO_STEADY_M or turn > 0.1:
        raise HandEyeError(f"its {len(poses)} tf echo lookups differ by up to {shift * 1000:.1f} mm and "
                           f"{turn:.2f} deg: the camera moved while it was echoed (an eye-to-hand camera stays "
                           f"put; for a camera on the arm, give the recording with its tf)")
    base = camera = None
    for pattern in TF_ECHO_FRAMES:
        if (m := pattern.search(text)) is not None:
            base, camera = (_frame_name(name, what) for name, what in zip(m.groups(), ("base", "camera")))
            break
    return HandEye(poses[-1], base, camera, "tf_echo")


def camera_frame_problem(name: str) -> str | None:
    """What the tf frame ``name`` is when it is not an optical frame of the colour camera, or
    None when it is one.

    The test goes by realsense-ros's names: a body frame (``camera_link``, ``camera_color_frame``:
    x forward, z up) is no optical frame, and the depth and infrared cameras' optical frames lie
    15 mm or more from the colour camera's.

    Args:
        name: the tf frame.

    Returns:
        What it is (``"a body frame"``, ``"the depth or infrared camera's"``), or None.
    """
    lower = name.lower()
    if "optical" not in lower:
        return "a body frame"
    if "depth" in lower or "infra" in lower:
        return "the depth or infrared camera's"
    return None


def _is_recording(path: Path) -> bool:
    """Whether ``path`` is a recording (``.bag``, ``.mcap``, a rosbag2 folder or its ``.db3``, or
    a folder of one ``.mcap``), whose ``/tf_static`` may hold the camera's pose."""
    from apple_cli.inputkind import RECORDING_SUFFIXES

    if path.suffix.lower() in RECORDING_SUFFIXES:
        return path.is_file()
    return path.is_dir() and ((path / "metadata.yaml").is_file() or len(list(path.glob("*.mcap"))) == 1)


def _recorded_tf(path: Path) -> tuple[list[dict], list[dict]]:
    """The tf messages of a recording's ``/tf_static`` and ``/tf`` topics (or a namespace's), as
    the YAML forms :func:`_tf_chain` takes.

    Returns:
        ``(fixed, moving)``: the ``/tf_static`` messages and the ``/tf`` ones.

    Raises:
        HandEyeError: an unreadable recording, or one without ``/tf_static``.
    """
    from apple_cli.recordings.base import RecordingError, open_any_reader

    try:
        reader = open_any_reader(path)
    except RecordingError as exc:
        raise HandEyeError(str(exc)) from None
    try:
        conns = [c for c in reader.connections  # tf/tfMessage: what ROS 1 recorded before tf2
                 if c.topic.rsplit("/", 1)[-1] in ("tf_static", "tf") and c.msgtype in TF_TYPES]
        if not any(c.topic.endswith("tf_static") for c in conns):
            raise NoRecordedTf(f"{path}: the recording has no /tf_static (tf2_msgs/TFMessage) to take the camera's "
                               f"pose from: record it with the robot's tf (e.g. ros2 bag record -a)")
        fixed, moving = [], []
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            (fixed if conn.topic.endswith("tf_static") else moving).append({"transforms": [
                {"header": {"frame_id": t.header.frame_id,  # rosbags gives ROS 1 stamps ROS 2's names
                            "stamp_ns": t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec},
                 "child_frame_id": t.child_frame_id,
                 "transform": {"translation": {k: getattr(t.transform.translation, k) for k in "xyz"},
                               "rotation": {k: getattr(t.transform.rotation, k) for k in "xyzw"}}}
                for t in msg.transforms]})
        return fixed, moving
    except HandEyeError:
        raise
    except Exception as exc:  # rosbags raises many types for broken files
        raise HandEyeError(f"{path}: cannot read its tf ({one_line(exc) or type(exc).__name__})") from None
    finally:
        reader.close()


def read_hand_eye(path: str | Path, base_frame: str | None = None) -> HandEye:
    """An eye-to-hand calibration from a file: what ``tf2_echo`` prints (:func:`_parse_tf_echo`,
    whatever the suffix), ``.npy`` (a 4x4 or 3x4 ``[R|t]`` array),
    ``.yaml``/``.yml``/``.calib`` (easy_handeye, easy_handeye2, any of the JSON forms written
    as YAML, echoed tf messages, or a ROS 2 YAML launch file), ``.launch``/``.xml``/``.py`` (an
    XML or Python launch file; a launch file's ``static_transform_publisher`` nodes give the
    transform, :func:`publisher_transform`), a recording (its ``/tf_static``, the chain composed as for
    echoed tf), else JSON (a nested list, 4x4 or 3x4, ``{"matrix": ...}``, a transform, a
    TransformStamped, easy_handeye's dict).

    Args:
        path: the file or recording.
        base_frame: for tf (echoed, recorded or launched), the frame to compose the chain up to, instead
            of the tree's root (``base_link`` where the tree goes on to ``odom`` and ``map``);
            other forms are read as they are.

    Returns:
        The calibration, with the tf names of its frames when the file gives them.

    Raises:
        HandEyeError: unreadable or none of the forms; a tf2_echo printout whose lookups all
            failed or disagree; eye-in-hand; a named camera frame that is
            not the colour camera's optical frame, or that is the base frame too; not a rigid
            transform (a mirror included, and a transposed one named as such); or a translation
            beyond ``MAX_CAMERA_TO_BASE_M`` (millimetres, not metres).
    """
    p = Path(path)
    if _is_recording(p):
        from apple_cli.inputkind import recording_name

        try:
            return _checked(p, _tf_chain(*_recorded_tf(p), recording=recording_name(p), base_frame=base_frame))
        except HandEyeError as exc:
            said = str(exc)
            raise type(exc)(said if said.startswith(f"{p}: ") else f"{p}: {said}") from None
        except (ValueError, KeyError, TypeError) as exc:  # a transform the recorder got wrong
            raise HandEyeError(f"{p}: its tf holds a transform that is not one ({one_line(exc)})") from None
    if not p.is_file():  # a pipe or a device would be read until it ends, perhaps never
        raise HandEyeError(f"{p}: " + ("no such file" if not p.exists() else
                                       "a folder, not a calibration file" if p.is_dir() else "not a file or folder"))
    if (note := stage_file_note(p, "not a calibration")) is not None:  # a pick.json holds a pose too
        raise HandEyeError(f"{p}: {note}")
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ValueError(f"{size} bytes, more than a calibration holds")
        if p.suffix.lower() == ".npy":
            m = np.load(p, allow_pickle=False)
            if m.dtype.kind not in "iuf":  # strings, complex, records: casting would hide what is wrong
                raise ValueError(f"the array holds {m.dtype} values, not real numbers")
            calibration = HandEye(m)
        elif is_tf_echo(text := p.read_text(encoding="utf-8-sig")):
            calibration = _parse_tf_echo(text)
        elif p.suffix.lower() in YAML_SUFFIXES:
            calibration = _parse(_read_yaml(text), base_frame)
        elif p.suffix.lower() in LAUNCH_SUFFIXES:
            calibration = _parse_launch(text, p.suffix.lower() == ".py", base_frame)
        else:
            try:
                data = json.loads(text)
            except json.JSONDecodeError as exc:  # its own words are about characters, not the file
                raise ValueError(f"neither JSON ({exc.msg}, line {exc.lineno}) nor what tf2_echo prints") from None
            calibration = _parse(data, base_frame)
        m = np.asarray(calibration.matrix, dtype=float)
        if m.shape == (3, 4):  # [R|t], as OpenCV's calibrateHandEye gives it: the row 0 0 0 1 is implied
            m = np.vstack([m, [0.0, 0.0, 0.0, 1.0]])
    except HandEyeError as exc:
        raise HandEyeError(f"{p}: {exc}") from None
    except (OSError, ValueError, KeyError, TypeError, AttributeError, RecursionError) as exc:
        # a KeyError's text is the bare key: say that it is missing
        why = f"no {exc.args[0]!r}" if isinstance(exc, KeyError) and exc.args else one_line(exc)
        raise HandEyeError(f"{p}: cannot read a 4x4 matrix or a translation + quaternion "
                           f"({why or type(exc).__name__})") from exc
    return _checked(p, HandEye(m, calibration.base_frame, calibration.camera_frame, calibration.form))


def _checked(p: Path, calibration: HandEye) -> HandEye:
    """``calibration`` when it is the eye-to-hand transform the clouds need.

    Raises:
        HandEyeError: see :func:`read_hand_eye`.
    """
    from apple_cli.camera import rigid_transform_problem

    frame_problem = calibration.camera_frame and camera_frame_problem(calibration.camera_frame)
    if frame_problem:
        raise HandEyeError(f"{p}: the calibration is of the tf frame {calibration.camera_frame!r}, {frame_problem}, "
                           f"not the colour camera's optical frame (x right, y down, z forward) that the clouds "
                           f"are in: calibrate against camera_color_optical_frame, or chain tf to it")
    if calibration.camera_frame is not None and calibration.camera_frame == calibration.base_frame:
        raise HandEyeError(f"{p}: the calibration names {calibration.camera_frame!r} as both the base and the "
                           f"camera frame: a transform from a frame to itself, which tf2 drops")
    if calibration.moving is not None:  # unit quaternions and translations: rigid at every stamp
        return calibration
    m = calibration.matrix
    problem = rigid_transform_problem(m)
    if problem is not None:
        raise HandEyeError(f"{p}: {problem}")
    shift = float(np.linalg.norm(m[:3, 3]))
    if shift > MAX_CAMERA_TO_BASE_M:
        raise HandEyeError(f"{p}: the camera lies {shift:.4g} m from the robot base; the translation must be "
                           f"metres (is it in millimetres?)")
    return calibration


def name_base_frame(calibration: HandEye, base_frame: str, path: str | Path) -> HandEye:
    """A calibration with its base frame named, for a file that names none.

    Args:
        calibration: what the file gave.
        base_frame: the name (``--base-frame``).
        path: the file, for messages.

    Returns:
        The :class:`HandEye`, its ``base_frame`` set.

    Raises:
        HandEyeError: the file (``path``) names another base frame.
    """
    if calibration.base_frame not in (None, base_frame):
        raise HandEyeError(f"{path}: the calibration is to {calibration.base_frame!r}, not {base_frame!r}")
    return replace(calibration, base_frame=base_frame)


def hand_eye_summary(path: str | Path) -> dict:
    """What ``info`` says of a calibration file, to check it before a robot uses it: the form
    and frame names, where the camera sits in the base frame and where it looks.

    Args:
        path: the calibration file (any form :func:`read_hand_eye` reads).

    Returns:
        ``path``, ``form``, ``base_frame``, ``camera_frame`` (None when unnamed),
        ``camera_position_m`` (the optical centre in the base frame), ``distance_m`` (from the
        base's origin), ``rotation_xyzw``, ``optical_axis`` (the camera's z, the direction it
        looks, in the base frame), ``down_angle_deg`` (that axis from the base's -z: about 0
        for a camera looking straight down on a base with z up, REP 103), ``matrix``.

    Raises:
        HandEyeError: as :func:`read_hand_eye`.
    """
    from apple_cli.camera import rotation_to_quaternion

    calibration = read_hand_eye(path)
    if calibration.moving is not None:
        raise HandEyeError(f"{path}: its tf moves the camera: it has no one pose to describe")
    m = calibration.matrix
    axis = m[:3, 2]
    return {"path": str(path), "form": calibration.form, "base_frame": calibration.base_frame,
            "camera_frame": calibration.camera_frame, "camera_position_m": m[:3, 3],
            "distance_m": float(np.linalg.norm(m[:3, 3])), "rotation_xyzw": rotation_to_quaternion(m[:3, :3]),
            "optical_axis": axis, "down_angle_deg": float(np.degrees(np.arccos(np.clip(-axis[2], -1.0, 1.0)))),
            "matrix": m}


def recorded_camera_pose(path: str | Path) -> dict | None:
    """What ``info`` says of where a recording's tf puts its camera, which ``--camera-to-base``
    takes from it.

    Args:
        path: the recording.

    Returns:
        None for a recording without ``/tf_static``; else ``base_frame``, ``camera_frame`` and
        ``moving``, with ``camera_position_m`` and ``optical_axis`` (in the base frame) for a
        fixed camera, ``moving_transforms`` (``parent -> child`` on ``/tf``) and ``span_ns``
        for a moving one, or ``problem`` for tf that cannot give the pose (no colour optical
        frame, several, ...).
    """
    try:
        calibration = read_hand_eye(path)
    except NoRecordedTf:
        return None
    except HandEyeError as exc:
        return {"problem": str(exc)}
    doc = {"base_frame": calibration.base_frame, "camera_frame": calibration.camera_frame,
           "moving": calibration.moving is not None}
    if calibration.moving is None:
        return {**doc, "camera_position_m": calibration.matrix[:3, 3], "optical_axis": calibration.matrix[:3, 2]}
    moving = [f"{parent} -> {child}" for parent, child, samples in calibration.moving.chain
              if not isinstance(samples, np.ndarray)]
    return {**doc, "moving_transforms": moving, "span_ns": list(calibration.moving.span_ns())}


def _read_yaml(text: str):
    """A YAML document (a file's text) through ruamel's safe loader (plain data only: no tags that
    build objects); a stream of several, as ``ros2 topic echo`` prints its messages (each ended by
    ``---``), is the list of its documents."""
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    try:
        docs = [d for d in YAML(typ="safe", pure=True).load_all(text) if d is not None]
        return docs[0] if len(docs) == 1 else docs or None
    except YAMLError as exc:  # its text quotes the file over several lines: the problem and its line
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ValueError(f"not YAML: {getattr(exc, 'problem', None) or exc}{where}") from None

