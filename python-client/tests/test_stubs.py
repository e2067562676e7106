"""The committed gRPC stubs must be what grpcio-tools generates from proto/ today."""

import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
STUBS = ROOT / "python-client" / "osteodrill" / "v1"
FILES = ["osteodrill_pb2.py", "osteodrill_pb2_grpc.py", "osteodrill_pb2.pyi"]


def test_stubs_match_the_proto(tmp_path):
    pytest.importorskip("grpc_tools")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "grpc_tools.protoc",
            "-I",
            str(ROOT / "proto"),
            f"--python_out={tmp_path}",
            f"--grpc_python_out={tmp_path}",
            f"--pyi_out={tmp_path}",
            str(ROOT / "proto/osteodrill/v1/osteodrill.proto"),
        ],
        check=True,
    )
    for name in FILES:
        fresh = (tmp_path / "osteodrill" / "v1" / name).read_text()
        committed = (STUBS / name).read_text()
        assert fresh == committed, (
            f"{name} drifted from proto/osteodrill/v1/osteodrill.proto: regenerate with\n"
            "  python -m grpc_tools.protoc -I proto --python_out=python-client --grpc_python_out=python-client "
            "--pyi_out=python-client proto/osteodrill/v1/osteodrill.proto"
        )


def test_stubs_import_inside_the_package():
    from osteodrill.v1 import osteodrill_pb2, osteodrill_pb2_grpc

    assert osteodrill_pb2.DESCRIPTOR.package == "osteodrill.v1"
    assert hasattr(osteodrill_pb2_grpc, "OsteodrillStub")
