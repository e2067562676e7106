"""A standard reflection client (grpcio-reflection, which speaks v1alpha) lists the service."""

import osteodrill
import pytest


def test_reflection_lists_the_service_and_its_methods(server):
    reflection = pytest.importorskip("grpc_reflection.v1alpha.proto_reflection_descriptor_database")
    with osteodrill.grpc_channel(server.address) as channel:
        db = reflection.ProtoReflectionDescriptorDatabase(channel)
        services = db.get_services()
        assert "osteodrill.v1.Osteodrill" in services and "grpc.health.v1.Health" in services
        from google.protobuf.descriptor_pool import DescriptorPool

        pool = DescriptorPool(db)
        svc = pool.FindServiceByName("osteodrill.v1.Osteodrill")
        assert {m.name for m in svc.methods} == {
            "GetServerInfo",
            "CreateSession",
            "GetSpec",
            "Reset",
            "Step",
            "StepStream",
            "CloseSession",
            "Snapshot",
            "Restore",
            "RunEpisodes",
        }
