"""Starting and stopping node processes: the one spawner of bringup, the bench and the tests.

- `node_command`: the command line of one of the package's nodes (`python -m
  cdpm_twin.nodes.<node> [args] --ros-args [--params-file F ...] [ros_args] [-p k:=v ...]`).
- `node_environment`: the environment of a node process: the caller's, with
  ROS_AUTOMATIC_DISCOVERY_RANGE defaulting to LOCALHOST (discover on this machine only,
  doc/design.md), ROS_DOMAIN_ID when one is given, this package's root first on PYTHONPATH
  (`python -m cdpm_twin...` must import this very package, installed or from the source
  tree) and the Fast DDS participant profile when one is given (else the node picks
  params/fastdds_profile.xml itself: node_runner.use_participant_profile).
- `start`: a command in its own process group, with its output in a log file (or a pipe);
  the process carries `log_path`. A group of its own, so that a signal to the starter's
  group (Ctrl-C in a terminal) does not reach it: its starter stops it, in the order it
  chooses (bringup: the recorder last, so that its bag holds what the others published).
- `stop`: SIGINT, wait, then SIGKILL to its process group; the exit code.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys

# the folder that holds the cdpm_twin package (the source tree's root, or site-packages)
PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DISCOVERY_RANGE_ENV = 'ROS_AUTOMATIC_DISCOVERY_RANGE'
PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'
STOP_TIMEOUT_S = 10.0      # from SIGINT to SIGKILL, unless the caller says otherwise


def node_command(node: str, params_file=None, extra_parameters: dict | None = None,
                 ros_args=(), args=()) -> list[str]:
    """The command line that runs one of the package's nodes with this python;
    params_file: one path, or a list of them (twin_container takes both nodes' files);
    ros_args: more ROS arguments after the files (a user's, passed through), then the
    `-p` of extra_parameters; args: the node's own arguments, before `--ros-args`."""
    cmd = [sys.executable, '-m', f'cdpm_twin.nodes.{node}', *args, '--ros-args']
    for path in ([params_file] if isinstance(params_file, str) else params_file or []):
        cmd += ['--params-file', str(path)]
    cmd += list(ros_args)
    for key, value in (extra_parameters or {}).items():
        cmd += ['-p', f'{key}:={value}']
    return cmd


def node_environment(env: dict | None = None, domain_id: int | None = None,
                     profile: str | None = None, extra: dict | None = None) -> dict:
    """The environment of a node process (module docstring): `env` (default: this
    process's), then `extra` on top."""
    environment = dict(os.environ if env is None else env)
    environment.setdefault(DISCOVERY_RANGE_ENV, 'LOCALHOST')
    if domain_id is not None:
        environment['ROS_DOMAIN_ID'] = str(domain_id)
    path = environment.get('PYTHONPATH', '')
    if PACKAGE_ROOT not in path.split(os.pathsep):
        environment['PYTHONPATH'] = os.pathsep.join(p for p in (PACKAGE_ROOT, path) if p)
    if profile is not None:
        environment[PROFILE_ENV] = profile
    environment.update(extra or {})
    return environment


def start(command, log_path: str | None = None, env: dict | None = None,
          cwd: str | None = None, stdout=None, stdin=None, log_mode: str = 'a',
          text: bool = False) -> subprocess.Popen:
    """Start `command` in its own process group with `env` (default: node_environment()).
    Output: stdout and stderr to `log_path`; with stdout=subprocess.PIPE as well, stdout to
    the pipe and stderr to the log; without a log, stdout as given (inherited, or a pipe
    that stderr joins)."""
    log = open(log_path, log_mode, encoding='utf-8') if log_path else None
    if log is not None:
        out, err = (stdout, log) if stdout is not None else (log, subprocess.STDOUT)
    else:
        out, err = stdout, (subprocess.STDOUT if stdout is not None else None)
    try:
        process = subprocess.Popen(
            [str(word) for word in command], cwd=cwd,
            env=node_environment() if env is None else env, stdin=stdin, stdout=out,
            stderr=err, text=text, start_new_session=True)
    finally:
        if log is not None:
            log.close()     # the child has its own descriptor
    process.log_path = log_path
    return process


def stop(process: subprocess.Popen | None, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
    """SIGINT, then SIGKILL to its process group after `timeout_s`; the exit code (None for
    no process)."""
    if process is None:
        return None
    if process.poll() is None:
        try:
            process.send_signal(signal.SIGINT)
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            kill(process)
    return process.returncode


def kill(process: subprocess.Popen) -> None:
    """SIGKILL to the process group of `process` (started by `start`: its own), and wait."""
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        process.kill()
    process.wait()
