"""chpo-launch (processes and composed), chpo-echo, and the console-script conventions
(``--ros-args -p``, ``--params-file``, exit codes) on real processes."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
import yaml

pytest.importorskip("rclpy")
pytest.importorskip("chpo_msgs.msg")

from chpo_msgs.msg import TaskSpec, Transition
from conftest import (
    REPO,
    RESPONDER,
    check_transitions,
    expected_transitions,
    load_module,
    stop_process,
)

from chpo_core.tasks import make_task
from chpo_ros.launch.graph import load_graph
from chpo_ros.tools import bag as bagmod

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]
FAULTS = "0/4:nan,0/7:dup"  # no timeouts: a loaded machine must not change the result


def episode_graph(tmp_path, **extra) -> dict:
    return {
        "num_envs": 1, "exit_on": ["sim"], "ready_timeout": 40, **extra,
        "nodes": [
            {"executable": "chpo-recorder",
             "params": {"bag_path": str(tmp_path / "bag"), "stats_period": 0.0}},
            {"executable": "chpo-sim",
             "params": {"task": "moving", "seed": 9, "max_episodes": 1,
                        "max_episode_steps": 60, "action_timeout": 10.0, "stats_period": 0.0,
                        "first_episode_id": 0}},  # the responder's faults name episode 0
            {"name": "responder", "cmd": ["python", str(RESPONDER)],
             "class": f"{RESPONDER}:ResponderNode", "per_env": True,
             "publishes": ["action"], "subscribes": ["task_spec", "observation"],
             "params": {"faults": FAULTS}},
        ],
    }


def run_launch(args: list[str], env: dict[str, str], timeout: float = 60.0
               ) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "chpo_ros.launch.launcher", *args], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=timeout)


def test_graph_expansion_is_data_driven() -> None:
    graph = load_graph({
        "num_envs": 3,
        "nodes": [{"executable": "chpo-recorder"},
                  {"executable": "chpo-sim", "params": {"seed": 10}},
                  {"executable": "chpo-policy"}, {"executable": "chpo-learner"}],
    })
    insts = {i.fqn: i for i in graph.instances()}
    assert sorted(insts) == ["/env_0/sim", "/env_1/sim", "/env_2/sim", "/learner", "/policy",
                             "/recorder"]
    assert [insts[f"/env_{i}/sim"].params["seed"] for i in range(3)] == [10, 11, 12]
    sim = insts["/env_1/sim"].params
    assert sim["wait_for_subscribers"] == 2 and sim["wait_for_action_publishers"] == 1
    assert insts["/recorder"].params["env_namespaces"] == ["/env_0", "/env_1", "/env_2"]
    assert insts["/policy"].params["wait_for_action_subscribers"] == 2  # sim + recorder
    pubs, subs = graph.expected_endpoints(insts["/policy"])
    assert pubs == {"/env_0/action", "/env_1/action", "/env_2/action"}
    assert "/env_2/observation" in subs
    learner = insts["/learner"]
    assert learner.params["env_namespaces"] == ["/env_0", "/env_1", "/env_2"]
    assert graph.expected_endpoints(learner) == (set(), {"/env_0/task_spec", "/env_1/task_spec",
                                                         "/env_2/task_spec"})
    assert "wait_for_action_subscribers" not in learner.params  # not on the control path
    with pytest.raises(ValueError, match="exit_on names unknown nodes"):
        load_graph({"exit_on": ["nope"], "nodes": [{"executable": "chpo-sim"}]})
    with pytest.raises(ValueError, match="unknown node keys"):
        load_graph({"nodes": [{"executable": "chpo-sim", "parms": {}}]})


def test_a_custom_bridge_declared_is_env_gets_the_start_up_gates() -> None:
    """A robot bridge started from ``cmd`` waits like chpo-sim does when it says is_env."""
    graph = load_graph({"num_envs": 2, "nodes": [
        {"name": "bridge", "cmd": ["python", "-m", "my_robot.bridge"], "is_env": True,
         "publishes": ["task_spec", "observation"], "subscribes": ["action"],
         "offset_params": ["seed"], "params": {"seed": 3}},
        {"executable": "chpo-recorder"}, {"executable": "chpo-policy"}]})
    insts = {i.fqn: i for i in graph.instances()}
    bridge = insts["/env_1/bridge"].params
    assert bridge["wait_for_subscribers"] == 2 and bridge["wait_for_action_publishers"] == 1
    assert bridge["seed"] == 4
    plain = load_graph({"nodes": [{"name": "bridge", "cmd": ["python", "-m", "x"],
                                   "per_env": True}]}).instances()[0].params
    assert "wait_for_subscribers" not in plain  # no is_env: no gates


def test_shipped_training_and_evaluation_graphs_load() -> None:
    from chpo_core.config import TrainConfig
    from chpo_ros.launch.graph import training_graph

    graph = load_graph(REPO / "chpo_ros" / "launch" / "graphs" / "train.yaml")
    insts = {i.fqn: i for i in graph.instances()}
    policy, learner = insts["/policy"].params, insts["/learner"].params
    train_fields = set(TrainConfig.__dataclass_fields__)
    assert {k: v for k, v in policy.items() if k in train_fields} == {
        k: v for k, v in learner.items() if k in train_fields}
    assert [insts[f"/env_{i}/sim"].params["seed"] for i in range(4)] == [0, 1, 2, 3]
    # The sims serve the task the policy's and learner's networks are built for.
    import json

    task_cfg = TrainConfig(**{k: v for k, v in learner.items()
                              if k in ("task", "num_zones", "cost_mode", "zone_layout")})
    sim_kwargs = json.loads(insts["/env_0/sim"].params["task_kwargs"])
    assert {**task_cfg.task_kwargs(), "zone_layout": "uniform"} == sim_kwargs
    assert policy["wait_for_action_subscribers"] == 2 and policy["mode"] == "train"
    assert all(insts[f"/env_{i}/sim"].params["training_mode"] for i in range(4))
    # the default configuration: one process, the numpy actor (the lockstep goals)
    assert graph.composed and policy["rollout_actor"] == learner["rollout_actor"] == "numpy"
    built = load_graph(training_graph("moving"))
    assert built.composed and built.nodes[2].params["rollout_actor"] == "numpy"
    assert not load_graph(training_graph("moving", composed=False)).composed
    data = training_graph("parking", num_envs=2, seed=3, train={"num_zones": 2})
    sims = [i for i in load_graph(data).instances() if i.name == "sim"]
    assert [s.params["seed"] for s in sims] == [3000, 3001]
    graph = load_graph(REPO / "chpo_ros" / "launch" / "graphs" / "eval.yaml")
    assert graph.exit_on == ["sim"] and graph.nodes[0].params["deterministic"] is True


def test_full_lockstep_episode_through_chpo_launch(tmp_path, ros_env) -> None:
    """sim + recorder + a responder process: the recorded transitions equal headless."""
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump(episode_graph(tmp_path)))
    start = time.monotonic()
    proc = run_launch([str(path)], ros_env())
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "chpo-launch: ready" in out and "sim finished; stopping" in out
    assert "[env_0/sim]" in out and "[recorder]" in out  # forwarded, prefixed logs
    assert "SIGKILL" not in out  # everything stopped on SIGTERM
    expected = expected_transitions(_responder(), make_task("moving"), 9, FAULTS, 60)
    assert bagmod.is_complete(tmp_path / "bag")  # the recorder closed it on SIGTERM
    try:
        check_transitions(bagmod.read_messages(tmp_path / "bag", Transition), expected)
    except AssertionError as err:  # the nodes' logs say which messages were missing
        raise AssertionError(f"{err}\n--- chpo-launch output ---\n{out}") from None
    assert time.monotonic() - start < 30


def test_composed_mode_runs_the_same_episode_in_one_process(tmp_path, ros_env) -> None:
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump(episode_graph(tmp_path)))
    proc = run_launch([str(path), "--composed", "--executor", "events"], ros_env())
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "created env_0/responder" in out and "chpo-launch: ready" in out
    expected = expected_transitions(_responder(), make_task("moving"), 9, FAULTS, 60)
    check_transitions(bagmod.read_messages(tmp_path / "bag", Transition), expected)


def test_cli_graph_and_missing_executables(tmp_path, ros_env) -> None:
    proc = run_launch(["--sim", "parking", "--num-envs", "2", "--recorder",
                       "-p", "sim.seed=4", "-p", "recorder.record_bag=false", "--print"],
                      ros_env())
    assert proc.returncode == 0, proc.stderr
    assert "/env_1/sim: chpo-sim {'task': 'parking', 'seed': 5" in proc.stdout
    assert "'record_bag': False" in proc.stdout
    proc = run_launch(["--node", "chpo-nonexistent"], ros_env())  # a clear error, no crash
    assert proc.returncode == 1 and "'chpo-nonexistent' not found" in proc.stdout
    proc = run_launch(["--sim", "moving", "--policy", "--learner", "--recorder", "--print"],
                      ros_env())
    assert proc.returncode == 0, proc.stderr
    assert "/policy: chpo-policy {'env_namespaces': ['/env_0'], " in proc.stdout
    assert "'wait_for_action_subscribers': 2" in proc.stdout  # the sim and the recorder
    proc = run_launch(["--sim", "moving", "-p", "nobody.x=1"], ros_env())
    assert proc.returncode == 1 and "no node named 'nobody'" in proc.stdout


def test_params_file_ros_args_and_echo(tmp_path, ros_env) -> None:
    """--params-file and -p reach the node; chpo-echo prints the latched TaskSpec."""
    params = tmp_path / "sim.yaml"
    params.write_text(yaml.safe_dump({"/**/chpo_sim": {"ros__parameters": {
        "task": "moving", "num_zones": 2, "cost_limits": [2.5]}}}))
    env = ros_env()
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim_nodes.sim_node", "--ros-args", "-r", "__ns:=/env_0",
         "--params-file", str(params), "-p", "seed:=5", "-p", "rate_hz:=40"],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        echo = subprocess.run(
            [sys.executable, "-m", "chpo_ros.tools.echo", "/env_0/task_spec", "--count", "1",
             "--timeout", "30"], cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
        assert echo.returncode == 0, echo.stderr
        lines = echo.stdout.splitlines()
        assert "obs_dim: 14" in lines and "task_name: moving" in lines  # 10 + 2 * 2 zones
        assert "cost_limits: [2.5]" in lines and "cost_names: [zone]" in lines
        typed = subprocess.run(
            [sys.executable, "-m", "chpo_ros.tools.echo", "/env_0/task_spec", "--type",
             "chpo_msgs/msg/TaskSpec", "--count", "1", "--no-arrays"],
            cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
        assert typed.returncode == 0 and "param_mask: <6 items>" in typed.stdout
    finally:
        out, err = stop_process(sim)
    assert sim.returncode == 0, err  # SIGTERM is a clean stop
    assert "waiting for 1 observation subscriber" in err


def test_bad_parameters_and_help_exit_cleanly(ros_env) -> None:
    proc = subprocess.run([sys.executable, "-m", "sim_nodes.sim_node", "--ros-args", "-p",
                           "task:=nope"], cwd=REPO, env=ros_env(), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "invalid configuration" in proc.stderr
    assert "task must be one of" in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "chpo_ros.nodes.recorder_node", "--help"],
                          cwd=REPO, env=ros_env(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "flush_every (int, default 1" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "chpo_ros.tools.echo", "/nothing", "--timeout",
                           "0.5"], cwd=REPO, env=ros_env(), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 1 and "no publisher of /nothing appeared" in proc.stderr
    assert TaskSpec.INTERFACE_VERSION == 1


def _responder():
    return load_module(RESPONDER, "chpo_test_responder")
