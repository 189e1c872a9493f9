"""The CLI's surface: --help, --version, and only working commands listed."""

import subprocess
import sys

import multilog_bpy


def test_version_and_help():
    out = subprocess.run([sys.executable, "-m", "multilog_bpy.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == f"multilog_bpy {multilog_bpy.__version__}"
    out = subprocess.run([sys.executable, "-m", "multilog_bpy.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "session" in out.stdout


def test_unknown_command_is_usage_error():
    out = subprocess.run([sys.executable, "-m", "multilog_bpy.cli", "frobnicate"], capture_output=True, text=True)
    assert out.returncode == 2 and "invalid choice" in out.stderr and "Traceback" not in out.stderr
