"""``chpo-launch``: start a graph of nodes, wait until it is wired, forward logs, stop it.

    chpo-launch graph.yaml                                   # see chpo_ros/launch/graph.py
    chpo-launch --sim moving --num-envs 2 --recorder -p sim.max_episodes=3 --exit-on sim
    chpo-launch graph.yaml --composed                        # all nodes in one process
    chpo-launch graph.yaml --processes                       # one process per node

Why hand-written: the project's ROS 2 stack installs from PyPI wheels, and no ROS 2
``launch`` package (nor the ``ros2`` CLI) is among them, so the launcher, its graph file
format (:mod:`chpo_ros.launch.graph`) and its readiness checks are the project's own.

Each node instance runs as its own process (``python -m module`` for known nodes, or the
executable / ``cmd``), with ``--ros-args -r __node:=NAME -r __ns:=NS --params-file FILE``.
Children inherit the launcher's environment plus the graph's ``env``; the launcher makes
sure it holds ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (default ``LOCALHOST``), a
``ROS_DOMAIN_ID`` (random in 1..101 if unset, printed) and a ``ROS_LOG_DIR`` (a temporary
folder if unset). Every child's output is forwarded line by line as ``[env_0/sim] ...``.

Ready means: every env's ``TaskSpec`` has been received by the launcher and every node
shows the publishers and subscriptions its kind declares in the ROS graph (the sims
themselves wait until their subscribers have matched before the first observation). Then
``chpo-launch: ready`` is printed. The graph stops on SIGINT/SIGTERM, after ``--duration``,
once every instance of the ``exit_on`` nodes has exited, or when a required node exits.
Stopping sends SIGTERM to every child except the sinks (recorder, learner), waits for them
to exit (each node first waits until its subscribers acknowledged what it published), then
SIGTERMs the sinks (the recorder records what is still arriving and closes its bag); a
child still running ``stop_timeout`` seconds after its SIGTERM is SIGKILLed. Exit code: 0,
1 if the graph failed (not ready in time, a node failed), or the first non-zero exit code
of an ``exit_on`` node.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import importlib.util
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Set as AbstractSet
from pathlib import Path
from typing import Any

from chpo_ros.launch.cpu_latency import DEVICE, hold_cpu_latency
from chpo_ros.launch.graph import NODE_KINDS, GraphSpec, Instance, load_graph

PREFIX = "chpo-launch:"
FASTDDS_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<!-- Written by chpo-launch. Participants keep announcing themselves every 100 ms for their
     first 4 s, so processes started together discover each other at once (with the default
     5 announcements, a participant created later can wait for the next 3 s announcement);
     reliable writers send heartbeats every 100 ms instead of 3 s, so acknowledgements (a
     finishing sim waits for them) come quickly. Neither changes how data is sent. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="chpo_fast_discovery" is_default_profile="true">
    <rtps><builtin><discovery_config>
      <initialAnnouncements><count>40</count><period><nanosec>100000000</nanosec></period>
      </initialAnnouncements>
    </discovery_config></builtin></rtps>
  </participant>
  <data_writer profile_name="chpo_writer" is_default_profile="true">
    <times><heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod></times>
  </data_writer>
</profiles>
"""


def say(text: str) -> None:
    print(f"{PREFIX} {text}", flush=True)


# ---------------------------------------------------------------------------- environment
def prepare_environment(graph: GraphSpec, base: dict[str, str] | None = None) -> dict[str, str]:
    """The children's environment (module docstring); also applied to this process."""
    env = dict(os.environ if base is None else base)
    env.update({k: str(v) for k, v in graph.env.items()})
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if not env.get("ROS_DOMAIN_ID"):
        env["ROS_DOMAIN_ID"] = str(random.randint(1, 101))
        say(f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} (random)")
    if not env.get("ROS_LOG_DIR"):
        env["ROS_LOG_DIR"] = tempfile.mkdtemp(prefix="chpo-launch-roslog-")
    if not env.get("FASTRTPS_DEFAULT_PROFILES_FILE") and not env.get(
            "FASTDDS_DEFAULT_PROFILES_FILE"):
        path = fastdds_profile()
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = env["FASTDDS_DEFAULT_PROFILES_FILE"] = path
    env["PYTHONUNBUFFERED"] = "1"
    return env


def fastdds_profile() -> str:
    """Path of :data:`FASTDDS_PROFILE` in the temp folder (written once, atomically)."""
    path = Path(tempfile.gettempdir()) / f"chpo-fastdds-profile-{os.getuid()}.xml"
    if not path.is_file() or path.read_text() != FASTDDS_PROFILE:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(FASTDDS_PROFILE)
        tmp.replace(path)
    return str(path)


# ---------------------------------------------------------------------------- readiness
class Monitor:
    """A small rclpy node of the launcher: sees the TaskSpecs and the graph's endpoints."""

    def __init__(self, graph: GraphSpec, instances: list[Instance], context: Any = None):
        import rclpy
        from chpo_msgs.msg import TaskSpec

        from chpo_ros.messages.topics import LATCHED, TASK_SPEC

        self.graph = graph
        self.instances = instances
        self.node = rclpy.create_node("chpo_launch_monitor", context=context,
                                      start_parameter_services=False)
        self.specs: dict[str, Any] = {}
        env_nodes = [i for i in instances if i.spec.is_env or (TASK_SPEC in
                     (i.spec.publishes or []) and i.spec.per_env)]
        self.spec_envs = sorted({ns for i in env_nodes for ns in i.envs})
        for ns in self.spec_envs:
            self.node.create_subscription(
                TaskSpec, f"{ns}/{TASK_SPEC}",
                functools.partial(self.specs.__setitem__, ns), LATCHED)

    def missing(self, skip: AbstractSet[str] = frozenset()) -> list[str]:
        """What is not ready yet (empty list: ready); ``skip`` lists labels to ignore."""
        out = [f"TaskSpec of {ns}" for ns in self.spec_envs if ns not in self.specs]
        for inst in self.instances:
            if inst.label in skip:
                continue
            pubs, subs = self.graph.expected_endpoints(inst)
            ns = inst.namespace or "/"
            try:
                have_pubs = {t for t, _ in self.node.get_publisher_names_and_types_by_node(
                    inst.name, ns)}
                have_subs = {t for t, _ in self.node.get_subscriber_names_and_types_by_node(
                    inst.name, ns)}
            except Exception:  # NodeNameNonExistentError: not discovered yet
                out.append(f"node {inst.fqn}")
                continue
            out += [f"{inst.fqn} publishing {t}" for t in sorted(pubs - have_pubs)]
            out += [f"{inst.fqn} subscribed to {t}" for t in sorted(subs - have_subs)]
        return out

    def destroy(self) -> None:
        self.node.destroy_node()


# ---------------------------------------------------------------------------- processes
def _command(inst: Instance, params_file: Path) -> list[str]:
    spec = inst.spec
    kind = NODE_KINDS.get(spec.executable)
    if spec.cmd:
        cmd = [sys.executable if c in ("python", "python3") else c for c in spec.cmd]
    elif kind is not None and kind.module:
        cmd = [sys.executable, "-m", kind.module]
    else:
        path = os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])
        exe = shutil.which(spec.executable, path=path)
        if exe is None:
            raise ValueError(f"executable {spec.executable!r} not found (not installed yet?)")
        cmd = [exe]
    cmd += ["--ros-args", "-r", f"__node:={inst.name}"]
    if inst.namespace:
        cmd += ["-r", f"__ns:={inst.namespace}"]
    return [*cmd, "--params-file", str(params_file)]


def _params_file(inst: Instance, folder: Path) -> Path:
    import yaml

    # rcl's YAML parser rejects empty sequences; an omitted parameter keeps its default.
    params = {k: v for k, v in inst.params.items() if v is not None and v != []}
    path = folder / f"{inst.label.replace('/', '__')}.yaml"
    path.write_text(yaml.safe_dump({inst.fqn: {"ros__parameters": params}}))
    return path


def node_command(inst: Instance, folder: Path) -> list[str]:
    """The command line that starts one node instance as its own process, its parameters
    written to a YAML file in ``folder`` (what ``chpo-launch`` runs; tools that restart a
    node by hand, such as ``benchmarks/soak.py``, use the same)."""
    return _command(inst, _params_file(inst, folder))


class ProcessGraph:
    """The children of one launch (start, forward output, stop)."""

    def __init__(self, instances: list[Instance], env: dict[str, str], stop_timeout: float):
        self.instances = instances
        self.env = env
        self.stop_timeout = stop_timeout
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._folder = Path(tempfile.mkdtemp(prefix="chpo-launch-params-"))

    def start(self) -> None:
        for inst in self.instances:
            cmd = node_command(inst, self._folder)
            proc = subprocess.Popen(cmd, env=self.env, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True, bufsize=1)
            self.procs[inst.label] = proc
            thread = threading.Thread(target=self._forward, args=(inst.label, proc),
                                      daemon=True)
            thread.start()
            self._threads.append(thread)
            say(f"started {inst.label} (pid {proc.pid}): {' '.join(cmd)}")

    def _forward(self, label: str, proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            with self._lock:
                sys.stdout.write(f"[{label}] {line}")
                sys.stdout.flush()

    def exited(self) -> dict[str, int]:
        return {label: p.returncode for label, p in self.procs.items() if p.poll() is not None}

    def stop(self) -> None:
        """SIGTERM the children in two waves (the sinks, e.g. the recorder, once the others
        have exited), wait ``stop_timeout`` for each wave, then SIGKILL leftovers."""
        last = [i.label for i in self.instances if i.spec.stop_last]
        first = [i.label for i in self.instances if not i.spec.stop_last]
        for wave in (first, last):
            self._stop_wave([lb for lb in reversed(wave) if lb in self.procs])
        for thread in self._threads:
            thread.join(timeout=2.0)
        shutil.rmtree(self._folder, ignore_errors=True)

    def _stop_wave(self, labels: list[str]) -> None:
        for label in labels:
            if self.procs[label].poll() is None:
                self.procs[label].send_signal(signal.SIGTERM)
        deadline = time.monotonic() + self.stop_timeout
        for label in labels:
            proc = self.procs[label]
            try:
                proc.wait(timeout=max(deadline - time.monotonic(), 0.0))
            except subprocess.TimeoutExpired:
                say(f"{label} ignored SIGTERM for {self.stop_timeout} s: SIGKILL")
                proc.kill()
                proc.wait()


# ---------------------------------------------------------------------------- the run
def _exit_on_labels(graph: GraphSpec, instances: list[Instance]) -> set[str]:
    return {i.label for i in instances if i.spec.name in graph.exit_on}


def _wait_ready(monitor: Monitor, spin: Any, graph: GraphSpec, failed: Any, stop: Any,
                finished: Any) -> bool:
    """Spin until nothing is missing; False on stop, a failed node or the timeout.

    ``finished()`` gives the labels of ``exit_on`` nodes that already exited cleanly (a
    short episode can end before the launcher has seen everything): they are not waited for,
    and once all ``exit_on`` nodes are done the graph counts as ready (it is about to stop).
    """
    start = time.monotonic()
    exit_on = _exit_on_labels(graph, monitor.instances)
    while True:
        done = finished()
        missing = monitor.missing(skip=done)
        if not missing or (exit_on and exit_on <= done):
            break
        if stop():
            return False
        failure = failed()
        if failure:
            say(f"not ready: {failure}")
            return False
        if time.monotonic() - start > graph.ready_timeout:
            say(f"not ready after {graph.ready_timeout} s; missing: {'; '.join(missing)}")
            return False
        spin(0.05)
    say(f"ready in {time.monotonic() - start:.2f} s "
        f"({len(monitor.instances)} node(s), {graph.num_envs} env(s))")
    return True


def run_processes(graph: GraphSpec, *, duration: float = 0.0) -> int:
    """Run ``graph`` as processes (module docstring); returns the exit code."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from chpo_ros.nodes.runtime import StopFlag

    instances = graph.instances()
    env = prepare_environment(graph)
    os.environ.update(env)
    stop = StopFlag()
    stop.install()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    monitor = Monitor(graph, instances)
    children = ProcessGraph(instances, env, graph.stop_timeout)
    exit_on = _exit_on_labels(graph, instances)
    code = 0
    try:
        children.start()

        def failures() -> str:
            bad = {k: c for k, c in children.exited().items() if c != 0 or k not in exit_on}
            return ", ".join(f"{k} exited with code {c}" for k, c in bad.items())

        def finished() -> set[str]:
            return {k for k, c in children.exited().items() if k in exit_on and c == 0}

        ready = _wait_ready(monitor, lambda t: rclpy.spin_once(monitor.node, timeout_sec=t),
                            graph, failures, lambda: bool(stop), finished)
        if not ready:
            code = 0 if stop else 1
        started = time.monotonic()
        while ready and not stop:
            exited = children.exited()
            if exit_on and exit_on <= set(exited):
                bad = [c for k, c in exited.items() if k in exit_on and c != 0]
                code = bad[0] if bad else 0
                say(f"{', '.join(sorted(exit_on))} finished; stopping")
                break
            gone = {k: c for k, c in exited.items()
                    if k not in exit_on and next(i for i in instances
                                                 if i.label == k).spec.required}
            if gone:
                say(f"{', '.join(f'{k} exited with code {c}' for k, c in gone.items())}; "
                    f"stopping")
                code = 1
                break
            if duration and time.monotonic() - started > duration:
                say(f"duration {duration} s reached; stopping")
                break
            rclpy.spin_once(monitor.node, timeout_sec=0.1)
    except ValueError as err:
        say(f"error: {err}")
        code = 1
    finally:
        children.stop()
        monitor.destroy()
        rclpy.try_shutdown()
    for label, c in children.exited().items():
        if c not in (0, -signal.SIGTERM):
            say(f"{label} exit code {c}")
    return code


def load_class(path: str) -> type:
    """``module:Class`` or ``path/to/file.py:Class``."""
    target, _, attr = path.rpartition(":")
    if target.endswith(".py"):
        spec = importlib.util.spec_from_file_location(Path(target).stem, target)
        if spec is None or spec.loader is None:
            raise ValueError(f"cannot load {target}")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    else:
        module = importlib.import_module(target)
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ValueError(f"{target} has no {attr!r}") from None


def run_composed(graph: GraphSpec, *, executor_kind: str = "events", duration: float = 0.0
                 ) -> int:
    """Run every node of ``graph`` in this process on one executor (``events`` or
    ``single``; both run one callback at a time)."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions

    from chpo_ros.nodes.runtime import StopFlag, make_executor, run_nodes

    instances = graph.instances()
    missing = [i.label for i in instances if not i.spec.node_class]
    if missing:
        say(f"error: composed mode needs a node class for {missing}")
        return 1
    env = prepare_environment(graph)
    os.environ.update(env)
    stop = StopFlag()
    stop.install()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[Any] = []
    executor = make_executor(executor_kind)
    monitor: Monitor | None = None
    try:
        for inst in instances:
            cls = load_class(inst.spec.node_class or "")
            overrides = [Parameter(k, value=v) for k, v in inst.params.items() if v != []]
            nodes.append(cls(inst.name, namespace=inst.namespace or "/",
                             parameter_overrides=overrides))
            say(f"created {inst.label} ({inst.spec.node_class})")
        monitor = Monitor(graph, instances)
        executor.add_node(monitor.node)
        for node in nodes:
            executor.add_node(node)
        watched = [n for n, i in zip(nodes, instances, strict=True) if i.spec.name in graph.exit_on]

        def finished() -> set[str]:
            return {i.label for n, i in zip(nodes, instances, strict=True)
                    if i.spec.name in graph.exit_on and n.finished}

        ready = _wait_ready(monitor, lambda t: executor.spin_once(timeout_sec=t), graph,
                            lambda: "", lambda: bool(stop), finished)
        if not ready:
            return 0 if stop else 1
        start = time.monotonic()

        def done() -> bool:
            if watched and all(n.finished for n in watched):
                return True
            return bool(duration) and time.monotonic() - start > duration

        for node in nodes:
            executor.remove_node(node)
        run_nodes(nodes, executor, lambda: bool(stop), done)
        codes = [n.exit_code for n in watched if n.exit_code]
        return codes[0] if codes else 0
    except ValueError as err:
        say(f"error: {err}")
        return 1
    finally:
        with contextlib.suppress(Exception):
            executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
        if monitor is not None:
            monitor.destroy()
        rclpy.try_shutdown()


# ---------------------------------------------------------------------------- CLI
def _parse_value(text: str) -> Any:
    import yaml

    return yaml.safe_load(text)


def graph_from_args(opts: argparse.Namespace) -> GraphSpec:
    """The graph of the YAML file (if any) with the CLI's additions and overrides."""
    data: dict[str, Any] = {}
    if opts.graph:
        import yaml

        data = yaml.safe_load(Path(opts.graph).read_text()) or {}
    nodes = [dict(n) for n in data.get("nodes", [])]

    def name_of(n: dict[str, Any]) -> str:
        kind = NODE_KINDS.get(n.get("executable", ""))
        return str(n.get("name") or (kind.default_name if kind else ""))

    names = {name_of(n) for n in nodes}

    def add(executable: str, **params: Any) -> None:
        kind = NODE_KINDS[executable]
        if kind.default_name not in names:
            nodes.append({"executable": executable, "params": params})
            names.add(kind.default_name)

    if opts.recorder:
        add("chpo-recorder")
    if opts.learner:
        add("chpo-learner")
    if opts.policy:
        add("chpo-policy")
    if opts.sim:
        add("chpo-sim", task=opts.sim)
    if opts.bridge:
        add("chpo-gym-bridge", env=opts.bridge)
    for exe in opts.node or []:
        nodes.append({"executable": exe})
    for item in opts.param or []:
        target, sep, value = item.partition("=")
        node_name, dot, param = target.partition(".")
        if not sep or not dot:
            raise ValueError(f"-p expects NODE.PARAM=VALUE, got {item!r}")
        for n in nodes:
            if name_of(n) == node_name:
                n.setdefault("params", {})[param] = _parse_value(value)
                break
        else:
            raise ValueError(f"-p {item!r}: no node named {node_name!r}")
    data["nodes"] = nodes
    if opts.num_envs:
        data["num_envs"] = opts.num_envs
    if opts.exit_on:
        data["exit_on"] = list(opts.exit_on)
    if opts.ready_timeout:
        data["ready_timeout"] = opts.ready_timeout
    if opts.stop_timeout:
        data["stop_timeout"] = opts.stop_timeout
    return load_graph(data)


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="chpo-launch", description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n", 1)[1])
    parser.add_argument("graph", nargs="?", help="graph YAML file (chpo_ros/launch/graph.py)")
    parser.add_argument("--num-envs", type=int, help="number of env namespaces")
    parser.add_argument("--sim", metavar="TASK", help="add chpo-sim serving TASK")
    parser.add_argument("--bridge", metavar="ENTRY", help="add chpo-gym-bridge for ENTRY")
    parser.add_argument("--recorder", action="store_true", help="add chpo-recorder")
    parser.add_argument("--policy", action="store_true", help="add chpo-policy")
    parser.add_argument("--learner", action="store_true", help="add chpo-learner")
    parser.add_argument("--node", action="append", metavar="EXECUTABLE",
                        help="add another executable (repeatable)")
    parser.add_argument("-p", "--param", action="append", metavar="NODE.PARAM=VALUE",
                        help="set a node parameter, VALUE in YAML syntax (repeatable)")
    parser.add_argument("--exit-on", action="append", metavar="NODE",
                        help="stop once every instance of NODE has exited (repeatable)")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--composed", action="store_true", default=None,
                      help="run all nodes in this process (one executor)")
    mode.add_argument("--processes", action="store_false", dest="composed",
                      help="one process per node, even if the graph says composed: true")
    parser.add_argument("--executor", default="events", choices=("events", "single"),
                        help="executor of the composed process (default: events)")
    parser.add_argument("--duration", type=float, default=0.0,
                        help="stop after this many seconds once ready (0: no limit)")
    parser.add_argument("--ready-timeout", type=float, help="seconds to wait for readiness")
    parser.add_argument("--stop-timeout", type=float, help="seconds between SIGTERM and SIGKILL")
    parser.add_argument("--cpu-latency-us", type=int, metavar="US",
                        help="hold a maximum CPU wake-up latency while the graph runs "
                        "(/dev/cpu_dma_latency, Linux PM QoS; 0 keeps idle CPUs polling: "
                        "faster lockstep, more power; needs root; chpo_ros/launch/cpu_latency.py)")
    parser.add_argument("--print", action="store_true", dest="print_only",
                        help="print the node instances and exit")
    opts = parser.parse_args(args)
    try:
        graph = graph_from_args(opts)
    except (ValueError, OSError, TypeError) as err:
        say(f"error: {err}")
        return 1
    if opts.print_only:
        for inst in graph.instances():
            print(f"{inst.fqn}: {inst.spec.executable or inst.spec.cmd} {inst.params}")
        return 0
    with contextlib.ExitStack() as stack:
        if opts.cpu_latency_us is not None:
            try:
                stack.enter_context(hold_cpu_latency(opts.cpu_latency_us))
            except (ValueError, OSError) as err:
                say(f"error: --cpu-latency-us {opts.cpu_latency_us}: {err}")
                return 1
            say(f"holding a CPU wake-up latency of at most {opts.cpu_latency_us} us "
                f"({DEVICE})")
        if graph.composed if opts.composed is None else opts.composed:
            return run_composed(graph, executor_kind=opts.executor, duration=opts.duration)
        return run_processes(graph, duration=opts.duration)


if __name__ == "__main__":
    sys.exit(main())
