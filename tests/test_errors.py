"""The error hierarchy (``taskgraph.errors``, ``sim_tasks.errors``) and how ``hetsim``
reports it: one line, exit 2 for bad input, exit 1 for a run that failed."""

import importlib
import inspect
import pkgutil

import pytest

import kernels
import profiles
import sim_tasks
import taskgraph
from profiles import Timeline
from sim_tasks.app import cli
from sim_tasks.app.runner import RunFailed
from sim_tasks.errors import (
    CheckpointError,
    DeviceError,
    GraphError,
    HetsimError,
    InputFileError,
    MachineError,
    OptionError,
    OutputError,
    RunFailure,
    SceneError,
    TaskFailed,
)
from sim_tasks.model.guard import GuardError

pytestmark = pytest.mark.timeout(120)

#: Error classes outside the tree, each with why (none today).
OUTSIDE_THE_TREE: set[str] = set()


def project_exception_classes() -> dict[str, type]:
    """Every exception class (not a warning) defined in hetsim's four packages, by its
    dotted name."""
    found = {}
    for package in (taskgraph, kernels, profiles, sim_tasks):
        names = [package.__name__]
        names += [m.name for m in pkgutil.walk_packages(package.__path__, package.__name__ + ".")]
        for name in names:
            module = importlib.import_module(name)
            for obj in vars(module).values():
                if (
                    inspect.isclass(obj)
                    and issubclass(obj, BaseException)
                    and not issubclass(obj, Warning)
                    and obj.__module__ == module.__name__
                ):
                    found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return found


def test_every_error_class_hetsim_defines_derives_from_hetsim_error():
    classes = project_exception_classes()
    # the walk sees the tree: a class that moved or vanished would shrink this set
    for cls in (HetsimError, SceneError, OptionError, InputFileError, CheckpointError):
        assert f"{cls.__module__}.{cls.__qualname__}" in classes
    for cls in (OutputError, MachineError, GraphError, DeviceError, TaskFailed, GuardError):
        assert f"{cls.__module__}.{cls.__qualname__}" in classes
    outside = {name for name, cls in classes.items() if not issubclass(cls, HetsimError)}
    assert outside == OUTSIDE_THE_TREE


def test_the_tree_keeps_the_builtin_bases_and_its_branches():
    for cls in (SceneError, OptionError, InputFileError, CheckpointError, OutputError):
        assert issubclass(cls, ValueError) and not issubclass(cls, RunFailure)
    for cls in (GraphError, MachineError):
        assert issubclass(cls, ValueError) and not issubclass(cls, RunFailure)
    for cls in (TaskFailed, GuardError, RunFailed, taskgraph.ShutdownTimeout):
        assert issubclass(cls, RunFailure) and issubclass(cls, RuntimeError)
    assert issubclass(DeviceError, RuntimeError) and not issubclass(DeviceError, RunFailure)
    # the application's errors are siblings: none is another's kind
    siblings = (SceneError, OptionError, InputFileError, CheckpointError, OutputError)
    for a in siblings + (MachineError,):
        assert [b for b in siblings if b is not a and issubclass(a, b)] == []
    # the old import paths still name the same classes
    from sim_tasks.app.outputs import OutputError as outputs_error
    from sim_tasks.model.scene import SceneError as scene_error
    from taskgraph.replay import MachineError as replay_error

    assert (scene_error, outputs_error, replay_error) == (SceneError, OutputError, MachineError)
    assert taskgraph.HetsimError is HetsimError and taskgraph.MachineError is MachineError


@pytest.fixture
def raised(monkeypatch):
    """Run ``hetsim ARGS`` and return (exit status, stderr lines, the class the command
    raised or None)."""
    seen = []

    def run(argv, capsys):
        command = cli.COMMANDS[argv[0]]

        def watched(args):
            try:
                return command(args)
            except BaseException as exc:
                seen.append(type(exc))
                raise

        monkeypatch.setitem(cli.COMMANDS, argv[0], watched)
        status = cli.main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        return status, err, (seen[0] if seen else None)

    return run


def _timeline(tmp_path):
    return str(Timeline(lanes=["gpu-control"]).save(tmp_path / "tl" / "timeline.json"))


CASES = {
    "a scene field": (["run", "--scene", "{bad_scene}", "--out", "{out}"], SceneError),
    "a size option": (["run", "--max-memory", "2X", "--out", "{out}"], OptionError),
    "a negative count": (["run", "--checkpoint-every", "-1", "--out", "{out}"], OptionError),
    "a missing checkpoint": (
        ["run", "--resume", "{tmp}/no.npz", "--out", "{out}"],
        CheckpointError,
    ),
    "a file as output folder": (["run", "--out", "{file}"], OutputError),
    "a report --step": (
        ["report", "{timeline}", "--step", "x", "--out", "{tmp}/r.html"],
        OptionError,
    ),
    "a report --extent-ms": (
        ["report", "{timeline}", "--extent-ms", "0", "--out", "{tmp}/r.html"],
        OptionError,
    ),
    "a missing timeline": (["report", "{tmp}/none.json", "--out", "{tmp}/r.html"], InputFileError),
    "a file that is no timeline": (["report", "{file}", "--out", "{tmp}/r.html"], InputFileError),
    "a replay timeline": (
        ["replay", "{tmp}/none.json", "--machine", "apu", "--out", "{out}"],
        InputFileError,
    ),
    "a replay machine": (
        ["replay", "{timeline}", "--machine", "nowhere", "--out", "{out}"],
        MachineError,
    ),
    "a replay machine file": (
        ["replay", "{timeline}", "--machine", "{machine}", "--out", "{out}"],
        MachineError,
    ),
    "a graph --out": (["graph", "--scene", "pile", "--out", "{tmp}/no/such/g.mmd"], OutputError),
    "a sweep list": (["sweep", "--scene", "pile", "--precisions", "float16"], OptionError),
    "a figure4 --step": (
        ["figure4", "--steps", "10", "--step", "10", "--out", "{out}"],
        OptionError,
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_each_bad_input_is_its_class_and_one_line_exit_2(case, tmp_path, capsys, raised):
    argv, expected = CASES[case]
    (tmp_path / "bad.toml").write_text("[box]\nwidth = -1\nheight = 1\n")
    (tmp_path / "a_file").write_text("not a folder, not a timeline\n")
    (tmp_path / "machine.toml").write_text("cpu_workers = 'three'\n")
    fill = {
        "tmp": str(tmp_path),
        "out": str(tmp_path / "out"),
        "file": str(tmp_path / "a_file"),
        "bad_scene": str(tmp_path / "bad.toml"),
        "machine": str(tmp_path / "machine.toml"),
        "timeline": _timeline(tmp_path),
    }
    status, err, cls = raised([a.format(**fill) for a in argv], capsys)
    assert cls is expected, err
    assert status == 2
    assert len(err) == 1 and err[0].startswith(f"hetsim {argv[0]}: error: "), err


def _raising(exc):
    def command(args):
        raise exc

    return command


@pytest.mark.parametrize(
    "exc, status, prefix",
    [
        (TaskFailed("collide", 3, "cpu-worker-0", ZeroDivisionError("x")), 1, ""),
        (GuardError(4, "small", 7, "position", [float("nan"), 0.0]), 1, ""),
        (taskgraph.ShutdownTimeout("worker cpu-worker-1 did not stop"), 1, ""),
        (DeviceError("no OpenCL device matches 'h100'"), 2, "error: "),
        (HetsimError("a new kind of bad input"), 2, "error: "),
    ],
)
def test_the_command_catches_hetsim_errors_once(exc, status, prefix, monkeypatch, capsys):
    monkeypatch.setitem(cli.COMMANDS, "devices", _raising(exc))
    assert cli.main(["devices"]) == status
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"hetsim devices: {prefix}{exc}"]


def test_an_error_outside_the_tree_is_not_swallowed(monkeypatch):
    monkeypatch.setitem(cli.COMMANDS, "devices", _raising(KeyError("a bug")))
    with pytest.raises(KeyError, match="a bug"):
        cli.main(["devices"])
