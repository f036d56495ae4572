"""An S3-compatible server on loopback for the object-store tests: moto in server mode.

`moto_s3()` starts `moto.server.ThreadedMotoServer` on 127.0.0.1 (a free port), yields the
environment a client needs (`AWS_ENDPOINT_URL` and dummy credentials, which botocore, s3fs and
subprocesses such as Ray nodes all read) and stops the server on exit. Nothing leaves the machine.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator

import pytest

CREDENTIALS = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1"}


def need_s3() -> None:
    """Skip (with the reason) where the test extra's S3 packages are missing."""
    for module in ("moto.server", "s3fs", "boto3"):
        pytest.importorskip(module, reason=f"{module} is in dtofsim's `test` extra (pip install -e '.[test]')")


@contextlib.contextmanager
def moto_s3() -> Iterator[dict[str, str]]:
    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # one line per request otherwise
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    try:
        host, port = server.get_host_and_port()
        yield {**CREDENTIALS, "AWS_ENDPOINT_URL": f"http://{host}:{port}"}
    finally:
        server.stop()


def client(env: dict[str, str]):
    import boto3

    return boto3.client("s3", endpoint_url=env["AWS_ENDPOINT_URL"], region_name=env["AWS_DEFAULT_REGION"],
                        aws_access_key_id=env["AWS_ACCESS_KEY_ID"], aws_secret_access_key=env["AWS_SECRET_ACCESS_KEY"])


def use_env(monkeypatch: pytest.MonkeyPatch, env: dict[str, str]) -> None:
    """Point this process's S3 clients at the server (and drop s3fs instances made for another one)."""
    import s3fs

    for key, value in env.items():
        monkeypatch.setenv(key, value)
    for key in ("AWS_PROFILE", "AWS_SESSION_TOKEN", "AWS_CONFIG_FILE", "AWS_SHARED_CREDENTIALS_FILE"):
        monkeypatch.delenv(key, raising=False)
    s3fs.S3FileSystem.clear_instance_cache()


def objects(env: dict[str, str], bucket: str, prefix: str = "") -> dict[str, bytes]:
    """Every object under `prefix` → its bytes."""
    c = client(env)
    out = {}
    for page in c.get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix):
        for obj in page.get("Contents", []):
            out[obj["Key"]] = c.get_object(Bucket=bucket, Key=obj["Key"])["Body"].read()
    return out


def environ_with(env: dict[str, str]) -> dict[str, str]:
    """os.environ plus the server's variables (for subprocesses)."""
    return {**os.environ, **env}
