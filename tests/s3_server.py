"""A real S3 API on 127.0.0.1 for tests and benchmarks: moto's standalone server in its own process.

``S3Server`` starts ``moto_server`` (moto[server] from PyPI) on a free port, waits until it answers, and
exposes the standard environment variables that botocore/s3fs (and so zarr's FsspecStore) read:
``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``, ``AWS_DEFAULT_REGION`` and ``AWS_ENDPOINT_URL``.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class S3Server:
    def __init__(self):
        self.port = free_port()
        self.endpoint = f"http://127.0.0.1:{self.port}"
        self.env = {
            "AWS_ACCESS_KEY_ID": "e2data-test",
            "AWS_SECRET_ACCESS_KEY": "e2data-test-secret",
            "AWS_DEFAULT_REGION": "us-east-1",
            "AWS_ENDPOINT_URL": self.endpoint,
        }
        exe = Path(sys.executable).with_name("moto_server")
        cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "moto.server"]
        self.proc = subprocess.Popen(
            [*cmd, "-H", "127.0.0.1", "-p", str(self.port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        deadline = time.time() + 30
        while True:
            try:
                urllib.request.urlopen(f"{self.endpoint}/moto-api/", timeout=1).close()
                break
            except OSError:
                if self.proc.poll() is not None or time.time() > deadline:
                    self.stop()
                    raise RuntimeError(f"moto_server did not start on port {self.port}") from None
                time.sleep(0.05)

    def filesystem(self):
        """A fresh (uncached) s3fs file system on this server."""
        import s3fs

        return s3fs.S3FileSystem(
            key=self.env["AWS_ACCESS_KEY_ID"],
            secret=self.env["AWS_SECRET_ACCESS_KEY"],
            endpoint_url=self.endpoint,
            skip_instance_cache=True,
        )

    def make_bucket(self, name: str) -> str:
        self.filesystem().mkdir(name)
        return name

    def apply_env(self) -> dict:
        """Set the variables in os.environ; returns the previous values for ``restore_env``."""
        old = {k: os.environ.get(k) for k in self.env}
        os.environ.update(self.env)
        return old

    @staticmethod
    def restore_env(old: dict) -> None:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@contextmanager
def serving(bucket: str):
    """A server with ``bucket``, its variables in os.environ and s3fs's instance cache cleared around it (a
    test fixture's body); stopped and the environment restored afterwards."""
    import s3fs

    server = S3Server()
    old = server.apply_env()
    s3fs.S3FileSystem.clear_instance_cache()
    try:
        server.make_bucket(bucket)
        yield server
    finally:
        s3fs.S3FileSystem.clear_instance_cache()
        server.stop()
        S3Server.restore_env(old)
