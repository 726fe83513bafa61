"""Click options shared by several subcommands."""

from __future__ import annotations

import functools
import math

import click

from apple_cli.recordings import TopicOverrides


class FiniteFloatRange(click.FloatRange):
    """``click.FloatRange`` that also refuses NaN and infinities: NaN passes every range
    check, and ``inf`` any range without an upper end."""

    def convert(self, value, param, ctx):
        number = super().convert(value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{number} is not a finite number.", param, ctx)
        return number


def topic_options(f):
    """``--camera --color-topic --depth-topic --color-info-topic --depth-info-topic``."""
    for name, what in reversed([("color-topic", "colour image"), ("depth-topic", "depth image"),
                                ("color-info-topic", "colour camera_info"), ("depth-info-topic", "depth camera_info")]):
        f = click.option(f"--{name}", default=None, metavar="TOPIC", help=f"Topic of the {what} (found when omitted).")(f)
    return click.option("--camera", default=None, metavar="NAMESPACE",
                        help="realsense-ros recordings of several cameras: the one to read (e.g. /cam_left/camera; "
                             "default: the first colour image's).")(f)


def topic_overrides(kwargs: dict) -> TopicOverrides:
    """Pop the topic options out of a command's kwargs."""
    return TopicOverrides(color=kwargs.pop("color_topic", None), depth=kwargs.pop("depth_topic", None),
                          color_info=kwargs.pop("color_info_topic", None),
                          depth_info=kwargs.pop("depth_info_topic", None), camera=kwargs.pop("camera", None))


# the stage output each command writes (inputkind.STAGE_MARKERS' first names; report's is none of them)
WRITES_STAGE = {"detect": "detect", "regions": "regions", "design-cup": "cup", "fit-force": "force"}


def own_output_folder(ctx, param, value):
    """``-o``'s check: a folder that holds another stage's output, or a chain's stage folders,
    is refused (a usage error). Written into, it would hold two stages' files, and every
    command after it would read it as both (``regions out/detect -o out/detect`` made the detect
    folder a regions folder too)."""
    from apple_cli.inputkind import stage_folders_in, stages_held

    if value is None:
        return value
    own = WRITES_STAGE.get(ctx.info_name)
    for kind, command, marker in stages_held(value):
        if kind != own:
            raise click.BadParameter(f"{value} is a {command} output folder ({marker}): {ctx.info_name} writes a "
                                     f"folder of its own; give another", ctx, param)
    if stages := stage_folders_in(value):
        raise click.BadParameter(f"{value} holds a chain's stage folders ({', '.join(p.name + '/' for _, p in stages)}"
                                 f"): give {ctx.info_name} a folder of its own", ctx, param)
    return value


def output_dir_option(f):
    """``-o/--output DIR`` (:func:`own_output_folder` checks it)."""
    return click.option("-o", "--output", "output", required=True, type=click.Path(file_okay=False),
                        callback=own_output_folder, help="Output folder (created when missing).")(f)


def require_lip(curvatures_mm, rim_diameter_mm: float, flags: str) -> None:
    """A usage error when a lip given on the command line (one or several) cannot end in the rim
    given with it (:func:`apple_cli.cup.lip_problem`); ``flags`` names the two options."""
    from apple_cli.cup import lip_problem

    problem = lip_problem(curvatures_mm, rim_diameter_mm)
    if problem:
        raise click.UsageError(f"{flags}: {problem}")


def cup_options(f):
    """``--cup-curvature-mm --cup-diameter-mm``; a lip that cannot end in the rim is a usage error."""
    command = f

    @functools.wraps(command)
    def checked(*args, **kwargs):
        require_lip(kwargs["cup_curvature_mm"], kwargs["cup_diameter_mm"], "--cup-curvature-mm, --cup-diameter-mm")
        return command(*args, **kwargs)

    checked = click.option("--cup-diameter-mm", default=30.0, show_default=True, type=FiniteFloatRange(min=1.0),
                           help="Outer rim diameter D_s of the cup; neighbourhoods are D_s/2 in radius.")(checked)
    return click.option("--cup-curvature-mm", default=25.0, show_default=True, type=FiniteFloatRange(min=1.0),
                        help="Curvature radius R_vs of the cup's lip (at least D_s/2: a lip's rim is a circle on "
                             "its sphere).")(checked)


def margin_options(f):
    """``--confidence --noise-floor``: the margins of the default method's labels; without
    either, both follow each cloud's noise gauge."""
    from apple_cli.regions import CONFIDENCE, GAUGE_MARGINS, NOISE_FLOOR

    table = ", ".join(f"{c:g} / {fl:g} at {g * 1e3:g} mm" for g, c, fl in GAUGE_MARGINS)
    auto = (f"Without margin options both follow each cloud's noise gauge (confidence / floor: {table}, "
            f"linear between, constant beyond)")
    f = click.option("--noise-floor", type=FiniteFloatRange(min=0), show_default="from the noise gauge",
                     help=f"robust: a floor under each standard error, in residual SDs over (D_s/2)^2, for the "
                          f"noise neighbouring points share. {auto}; given alone, the confidence is "
                          f"{CONFIDENCE:g}.")(f)
    return click.option("--confidence", type=FiniteFloatRange(min=0), show_default="from the noise gauge",
                        help=f"robust: standard errors the curvature must clear both limits by (higher: fewer, "
                             f"surer seats; 0: the plain rule). {auto}; given alone, the noise floor is "
                             f"{NOISE_FLOOR:g}.")(f)


def frame_name(ctx, param, value):
    """A tf frame name option (:func:`~apple_cli.export.require_frame_id`), else a usage error;
    None when not given."""
    from apple_cli.export import require_frame_id

    return None if value is None else require_frame_id(value, param.name.split("_")[0], click.BadParameter)


def camera_to_base_option(f):
    """``--camera-to-base FILE``: an eye-to-hand calibration (:func:`apple_cli.handeye.read_hand_eye`),
    read by the command itself so that a bad file is bad data (exit 1), not a usage error."""
    return click.option("--camera-to-base", type=click.Path(), default=None, metavar="FILE",
                        help="Eye-to-hand calibration, camera optical frame to robot base: a 4x4 or 3x4 [R|t] "
                             "(JSON or .npy), a ROS transform (JSON), an easy_handeye/easy_handeye2 file (YAML), "
                             "MoveIt's hand-eye launch file (.launch, .launch.py), "
                             "what `ros2 topic echo /tf_static` or `tf2_echo BASE CAMERA` prints, or a recording of "
                             "/tf_static (the chain composed); adds the poses in the base frame.")(f)


def pick_margin_option(f):
    """``--pick-margin-mm``: the clearance the pick keeps from unsuitable points."""
    return click.option("--pick-margin-mm", type=FiniteFloatRange(min=0), default=None,
                        show_default="a third of --cup-diameter-mm, 10 mm",
                        help="Clearance the pick keeps from every unsuitable point, for the robot's positioning "
                             "error; a pick that cannot keep it all gets full_clearance false.")(f)


def tool_options(f):
    """``--tool-diameter-mm --tool-length-mm``: the tool whose path to the seat is kept clear
    of the frame's other apples."""
    f = click.option("--tool-length-mm", type=FiniteFloatRange(min=0), default=100.0, show_default=True,
                     help="How far back from the seat the tool's path is kept clear of the frame's other apples; "
                          "0 checks nothing.")(f)
    return click.option("--tool-diameter-mm", type=FiniteFloatRange(min=1.0), default=None,
                        show_default="--cup-diameter-mm",
                        help="Width of the cup and the body it is mounted on, along the approach: a pick whose "
                             "path would run into another apple gets corridor_clear false.")(f)


def net_size(ctx, param, value):
    """A YOLO input size: a multiple of 32 up to ``MAX_NET_SIZE`` (None stays None)."""
    from apple_cli.detect.stage import net_size_problem

    if value is not None and (problem := net_size_problem(value)):
        raise click.BadParameter(problem)
    return value


def model_options(f):
    """``--cfg --weights --conf --class-id --img``: the Darknet model that finds the apples;
    ``--weights`` without ``--cfg`` is a usage error (the weights alone do not say the network)."""
    @functools.wraps(f)
    def checked(*args, **kwargs):
        if kwargs.get("weights") is not None and kwargs.get("cfg") is None:
            raise click.UsageError("--weights needs --cfg, the Darknet cfg the weights were made for")
        return f(*args, **kwargs)

    for args, kwargs in reversed([
        (("--cfg",), dict(type=click.Path(dir_okay=False), default=None,
                          help="Darknet cfg (default: the shipped apple model). Needs --weights, except the COCO "
                               "yolov3-tiny cfg, which finds the installed COCO weights.")),
        (("--weights",), dict(type=click.Path(dir_okay=False), default=None,
                              help="Darknet .weights or .safetensors matching --cfg.")),
        (("--conf",), dict(default=0.25, show_default=True, type=FiniteFloatRange(0, 1), help="Score threshold.")),
        (("--class-id",), dict(type=click.IntRange(min=0), default=None,
                               help="Class to keep (default: 'apple' from a names file, 47 for 80-class COCO, "
                                    "else 0).")),
        (("--img", "img_size"), dict(type=click.IntRange(min=32), default=None, callback=net_size,
                                     help="YOLO input size, a multiple of 32 (default: the cfg's; detect scales the "
                                          "shipped model's to each recording's view).")),
    ]):
        checked = click.option(*args, **kwargs)(checked)
    return checked


label_class_option = click.option(
    "--label-class", "label_class", multiple=True, type=click.IntRange(min=0), metavar="K",
    help="YOLO labels: the class that is apples (repeat for several; default: every class, with a warning when "
         "there are several).")


def progress(iterable, label: str, length: int | None = None):
    """A progress bar on stderr (hidden when stderr is not a terminal, so logs and error
    output stay clean)."""
    import sys

    return click.progressbar(iterable, label=label, length=length, file=sys.stderr,
                             hidden=not sys.stderr.isatty())


def warn(line: str) -> None:
    """A ``Warning: ...`` line on stderr: the run goes on (the library functions take it as
    their ``log``)."""
    click.echo(f"Warning: {line}", err=True)


def without_truth_folders(ctx, param, value):
    """Drop the ground-truth folders ``synth`` writes beside its recordings from a list of
    inputs, with a warning: ``synth OUT`` then ``detect OUT/*`` would read a truth folder's
    masks.png as a photo. Only such folders given is a usage error."""
    from apple_cli.inputkind import is_truth_folder

    truth = [v for v in value if is_truth_folder(v)]
    kept = tuple(v for v in value if v not in truth)
    if truth and not kept:
        raise click.BadParameter(f"{truth[0]} is synth's ground truth, not a recording: pass the recordings "
                                 "beside it", param_hint=param.human_readable_name)
    if truth:
        more = ", ..." if len(truth) > 1 else ""
        warn(f"skipped {len(truth)} synth ground-truth folder(s) ({truth[0]}{more}): truth, not recordings")
    return kept


def batch_options(f):
    """``--jobs --dask --force``: how a stage runs over many inputs."""
    f = click.option("--force", is_flag=True, help="Redo inputs whose outputs are newer than them.")(f)
    f = click.option("--dask", default=None, metavar="ADDRESS|local",
                     help="Run on Dask: 'local' starts a LocalCluster of --jobs workers, an address joins a scheduler.")(f)
    f = click.option("--jobs", default=1, show_default=True, type=click.IntRange(min=1),
                     help="Worker processes.")(f)
    return f


def finish_batch(failures, total: int) -> None:
    """Exit 1 naming every failed input (after the good ones were written)."""
    from apple_cli.batch import raise_for_failures

    if total > 1:  # a single input's failure is the Error line itself
        for f in failures:
            click.echo(f"warning: {f.message if f.message.startswith(f.item) else f.item + ': ' + f.message}", err=True)
    raise_for_failures(failures, total)


def motion_options(f):
    """``--safety --accel``: the holding force is m (g + accel) x safety."""
    f = click.option("--accel", default=0.0, show_default=True, type=FiniteFloatRange(min=0),
                     help="Acceleration (m/s^2) on top of gravity during motion.")(f)
    f = click.option("--safety", default=1.0, show_default=True, type=FiniteFloatRange(min=0, min_open=True),
                     help="Safety factor on the holding force.")(f)
    return f


class ListOptionCommand(click.Command):
    """A command whose ``multiple`` numeric options also take several values after one flag
    (``--curvature-mm 25 30 35`` as well as ``--curvature-mm 25 --curvature-mm 30``)."""

    list_options: tuple[str, ...] = ()

    def parse_args(self, ctx, args):
        out, flag, seen_value = [], None, False
        for arg in args:
            if flag and seen_value and _is_number(arg):
                out += [flag, arg]  # a further value: repeat the flag for click
                continue
            if flag and not seen_value:
                seen_value = True
            else:
                flag, seen_value = (arg, False) if arg in self.list_options else (None, False)
            out.append(arg)
        return super().parse_args(ctx, out)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def list_option_command(name: str, *flags: str, **settings):
    """``click.command`` (with its ``settings``) with :class:`ListOptionCommand` for ``flags``."""
    cls = type("ListOptionCommand_", (ListOptionCommand,), {"list_options": flags})
    return click.command(name, cls=cls, **settings)


def frame_range(ctx, param, value):
    """``A:B`` -> (A, B); ``A:`` -> (A, None); None -> (0, None)."""
    if value is None:
        return 0, None
    try:
        a, b = value.split(":")
        start, stop = int(a or 0), (int(b) if b else None)
    except ValueError:
        raise click.BadParameter("expected A:B, e.g. 0:30") from None
    if start < 0 or (stop is not None and stop <= start):
        raise click.BadParameter("need 0 <= A < B")
    return start, stop
