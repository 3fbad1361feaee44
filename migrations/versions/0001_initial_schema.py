"""Initial schema: the vector extension and every table of the scene graph.

Revision ID: 0001
Revises:
Create Date: 2026-12-12 21:30:17.320184
"""

from collections.abc import Sequence

import pgvector.sqlalchemy
import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


ENUMS = ("api_role", "session_status", "object_state", "provenance", "decision_kind")


def upgrade() -> None:
    op.execute("CREATE EXTENSION IF NOT EXISTS vector")
    op.create_table(
        "embedding_model",
        sa.Column("id", sa.BigInteger(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("version", sa.String(length=200), nullable=False),
        sa.Column("dim", sa.Integer(), nullable=False),
        sa.Column("card", postgresql.JSONB(astext_type=sa.Text()), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_embedding_model")),
        sa.UniqueConstraint("name", "version", name=op.f("uq_embedding_model_name_version")),
    )
    op.create_table(
        "robot",
        sa.Column("id", sa.UUID(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_robot")),
        sa.UniqueConstraint("name", name=op.f("uq_robot_name")),
    )
    op.create_table(
        "map",
        sa.Column("id", sa.UUID(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("embedding_model_id", sa.BigInteger(), nullable=True),
        sa.Column("visual_threshold", sa.Float(), nullable=False),
        sa.Column("applied_sessions", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.ForeignKeyConstraint(
            ["embedding_model_id"],
            ["embedding_model.id"],
            name=op.f("fk_map_embedding_model_id_embedding_model"),
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_map")),
        sa.UniqueConstraint("name", name=op.f("uq_map_name")),
    )
    op.create_table(
        "api_key",
        sa.Column("id", sa.UUID(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("prefix", sa.String(length=32), nullable=False),
        sa.Column("secret_hash", sa.String(length=200), nullable=False),
        sa.Column("role", sa.Enum("reader", "robot", "admin", name="api_role"), nullable=False),
        sa.Column("map_id", sa.UUID(), nullable=True),
        sa.Column("robot_id", sa.UUID(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("revoked_at", sa.DateTime(timezone=True), nullable=True),
        sa.ForeignKeyConstraint(["map_id"], ["map.id"], name=op.f("fk_api_key_map_id_map"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["robot_id"], ["robot.id"], name=op.f("fk_api_key_robot_id_robot"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_api_key")),
        sa.UniqueConstraint("prefix", name=op.f("uq_api_key_prefix")),
    )
    op.create_table(
        "session",
        sa.Column("id", sa.UUID(), nullable=False),
        sa.Column("map_id", sa.UUID(), nullable=False),
        sa.Column("robot_id", sa.UUID(), nullable=False),
        sa.Column("external_id", sa.String(length=200), nullable=False),
        sa.Column("status", sa.Enum("open", "applied", "failed", name="session_status"), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.Column("ended_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("applied_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("sequence", sa.Integer(), nullable=True),
        sa.Column("parameters", postgresql.JSONB(astext_type=sa.Text()), nullable=False),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("covered_region", postgresql.JSONB(astext_type=sa.Text()), nullable=True),
        sa.ForeignKeyConstraint(["map_id"], ["map.id"], name=op.f("fk_session_map_id_map"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["robot_id"], ["robot.id"], name=op.f("fk_session_robot_id_robot")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_session")),
        sa.UniqueConstraint("map_id", "robot_id", "external_id", name=op.f("uq_session_map_id_robot_id_external_id")),
        sa.UniqueConstraint("map_id", "sequence", name=op.f("uq_session_map_id_sequence")),
    )
    op.create_index(op.f("ix_session_map_id"), "session", ["map_id"], unique=False)
    op.create_index(op.f("ix_session_robot_id"), "session", ["robot_id"], unique=False)
    op.create_table(
        "change_set",
        sa.Column("id", sa.BigInteger(), nullable=False),
        sa.Column("session_id", sa.UUID(), nullable=False),
        sa.Column("map_id", sa.UUID(), nullable=False),
        sa.Column("sequence", sa.Integer(), nullable=False),
        sa.Column("visual_threshold", sa.Float(), nullable=False),
        sa.Column("embedding_model_id", sa.BigInteger(), nullable=True),
        sa.Column("matched_count", sa.Integer(), nullable=False),
        sa.Column("absent_count", sa.Integer(), nullable=False),
        sa.Column("new_count", sa.Integer(), nullable=False),
        sa.Column("unobserved_count", sa.Integer(), nullable=False),
        sa.Column("total_travel_distance", sa.Float(), nullable=False),
        sa.Column("parameters", postgresql.JSONB(astext_type=sa.Text()), nullable=False),
        sa.Column("applied_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.ForeignKeyConstraint(
            ["embedding_model_id"],
            ["embedding_model.id"],
            name=op.f("fk_change_set_embedding_model_id_embedding_model"),
        ),
        sa.ForeignKeyConstraint(["map_id"], ["map.id"], name=op.f("fk_change_set_map_id_map"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(
            ["session_id"], ["session.id"], name=op.f("fk_change_set_session_id_session"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_change_set")),
        sa.UniqueConstraint("session_id", name=op.f("uq_change_set_session_id")),
    )
    op.create_index(op.f("ix_change_set_map_id"), "change_set", ["map_id"], unique=False)
    op.create_table(
        "cluster",
        sa.Column("id", sa.UUID(), nullable=False),
        sa.Column("map_id", sa.UUID(), nullable=False),
        sa.Column("semantic_label", sa.String(length=200), nullable=False),
        sa.Column("embedding", pgvector.sqlalchemy.vector.VECTOR(), nullable=True),
        sa.Column("embedding_dim", sa.Integer(), nullable=True),
        sa.Column("view_count", sa.Integer(), nullable=False),
        sa.Column("merged_into_id", sa.UUID(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.Column("updated_session_id", sa.UUID(), nullable=True),
        sa.ForeignKeyConstraint(["map_id"], ["map.id"], name=op.f("fk_cluster_map_id_map"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["merged_into_id"], ["cluster.id"], name=op.f("fk_cluster_merged_into_id_cluster")),
        sa.ForeignKeyConstraint(
            ["updated_session_id"], ["session.id"], name=op.f("fk_cluster_updated_session_id_session")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_cluster")),
    )
    op.create_index(op.f("ix_cluster_map_id"), "cluster", ["map_id"], unique=False)
    op.create_table(
        "frame",
        sa.Column("id", sa.BigInteger(), nullable=False),
        sa.Column("session_id", sa.UUID(), nullable=False),
        sa.Column("external_id", sa.String(length=200), nullable=False),
        sa.Column("captured_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("width", sa.Integer(), nullable=False),
        sa.Column("height", sa.Integer(), nullable=False),
        sa.Column("media_type", sa.String(length=50), nullable=False),
        sa.Column("image", sa.LargeBinary(), nullable=False),
        sa.Column("camera_pose", postgresql.ARRAY(sa.Float()), nullable=True),
        sa.ForeignKeyConstraint(
            ["session_id"], ["session.id"], name=op.f("fk_frame_session_id_session"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_frame")),
        sa.UniqueConstraint("session_id", "external_id", name=op.f("uq_frame_session_id_external_id")),
    )
    op.create_table(
        "scene_edge",
        sa.Column("id", sa.BigInteger(), nullable=False),
        sa.Column("session_id", sa.UUID(), nullable=False),
        sa.Column("source", sa.String(length=100), nullable=False),
        sa.Column("target", sa.String(length=100), nullable=False),
        sa.Column("weight", sa.Float(), nullable=True),
        sa.Column("attributes", postgresql.JSONB(astext_type=sa.Text()), nullable=False),
        sa.ForeignKeyConstraint(
            ["session_id"], ["session.id"], name=op.f("fk_scene_edge_session_id_session"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_scene_edge")),
        sa.UniqueConstraint("session_id", "source", "target", name=op.f("uq_scene_edge_session_id_source_target")),
    )
    op.create_table(
        "scene_node",
        sa.Column("id", sa.BigInteger(), nullable=False),
        sa.Column("session_id", sa.UUID(), nullable=False),
        sa.Column("layer", sa.SmallInteger(), nullable=False),
        sa.Column("symbol", sa.String(length=100), nullable=False),
        sa.Column("semantic_label", sa.String(length=200), nullable=True),
        sa.Column("x", sa.Float(), nullable=False),
        sa.Column("y", sa.Float(), nullable=False),
        sa.Column("z", sa.Float(), nullable=False),
        sa.Column("attributes", postgresql.JSONB(astext_type=sa.Text()), nullable=False),
        sa.ForeignKeyConstraint(
            ["session_id"], ["session.id"], name=op.f("fk_scene_node_session_id_session"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_scene_node")),
        sa.UniqueConstraint("session_id", "symbol", name=op.f("uq_scene_node_session_id_symbol")),
    )
    op.create_table(
        "object",
        sa.Column("id", sa.UUID(), nullable=False),
        sa.Column("map_id", sa.UUID(), nullable=False),
        sa.Column("cluster_id", sa.UUID(), nullable=False),
        sa.Column("semantic_label", sa.String(length=200), nullable=False),
        sa.Column("state", sa.Enum("present", "absent", "unobserved", name="object_state"), nullable=False),
        sa.Column("x", sa.Float(), nullable=False),
        sa.Column("y", sa.Float(), nullable=False),
        sa.Column("z", sa.Float(), nullable=False),
        sa.Column("embedding", pgvector.sqlalchemy.vector.VECTOR(), nullable=True),
        sa.Column("embedding_dim", sa.Integer(), nullable=True),
        sa.Column("view_count", sa.Integer(), nullable=False),
        sa.Column("first_session_id", sa.UUID(), nullable=False),
        sa.Column("last_seen_session_id", sa.UUID(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.ForeignKeyConstraint(["cluster_id"], ["cluster.id"], name=op.f("fk_object_cluster_id_cluster")),
        sa.ForeignKeyConstraint(["first_session_id"], ["session.id"], name=op.f("fk_object_first_session_id_session")),
        sa.ForeignKeyConstraint(
            ["last_seen_session_id"], ["session.id"], name=op.f("fk_object_last_seen_session_id_session")
        ),
        sa.ForeignKeyConstraint(["map_id"], ["map.id"], name=op.f("fk_object_map_id_map"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_object")),
    )
    op.create_index(op.f("ix_object_cluster_id"), "object", ["cluster_id"], unique=False)
    op.create_index(op.f("ix_object_map_id"), "object", ["map_id"], unique=False)
    op.create_index("ix_object_map_id_semantic_label", "object", ["map_id", "semantic_label"], unique=False)
    op.create_table(
        "attribute",
        sa.Column("id", sa.BigInteger(), nullable=False),
        sa.Column("map_id", sa.UUID(), nullable=False),
        sa.Column("object_id", sa.UUID(), nullable=True),
        sa.Column("cluster_id", sa.UUID(), nullable=True),
        sa.Column("key", sa.String(length=200), nullable=False),
        sa.Column("value", postgresql.JSONB(astext_type=sa.Text()), nullable=True),
        sa.Column("vector", pgvector.sqlalchemy.vector.VECTOR(), nullable=True),
        sa.Column("vector_dim", sa.Integer(), nullable=True),
        sa.Column("provenance", sa.Enum("measured", "transferred", "inherited", name="provenance"), nullable=False),
        sa.Column("source_session_id", sa.UUID(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.CheckConstraint("(object_id IS NULL) <> (cluster_id IS NULL)", name=op.f("ck_attribute_one_owner")),
        sa.CheckConstraint("value IS NOT NULL OR vector IS NOT NULL", name=op.f("ck_attribute_has_value")),
        sa.ForeignKeyConstraint(
            ["cluster_id"], ["cluster.id"], name=op.f("fk_attribute_cluster_id_cluster"), ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(["map_id"], ["map.id"], name=op.f("fk_attribute_map_id_map"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(
            ["object_id"], ["object.id"], name=op.f("fk_attribute_object_id_object"), ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["source_session_id"],
            ["session.id"],
            name=op.f("fk_attribute_source_session_id_session"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_attribute")),
    )
    op.create_index("ix_attribute_cluster_id_key", "attribute", ["cluster_id", "key"], unique=False)
    op.create_index(op.f("ix_attribute_map_id"), "attribute", ["map_id"], unique=False)
    op.create_index("ix_attribute_object_id_key", "attribute", ["object_id", "key"], unique=False)
    op.create_table(
        "observation",
        sa.Column("id", sa.BigInteger(), nullable=False),
        sa.Column("session_id", sa.UUID(), nullable=False),
        sa.Column("symbol", sa.String(length=100), nullable=False),
        sa.Column("semantic_label", sa.String(length=200), nullable=False),
        sa.Column("x", sa.Float(), nullable=False),
        sa.Column("y", sa.Float(), nullable=False),
        sa.Column("z", sa.Float(), nullable=False),
        sa.Column("bbox_min", postgresql.ARRAY(sa.Float()), nullable=True),
        sa.Column("bbox_max", postgresql.ARRAY(sa.Float()), nullable=True),
        sa.Column("view_count", sa.Integer(), nullable=False),
        sa.Column("embedding", pgvector.sqlalchemy.vector.VECTOR(), nullable=True),
        sa.Column("embedding_dim", sa.Integer(), nullable=True),
        sa.Column("attributes", postgresql.JSONB(astext_type=sa.Text()), nullable=False),
        sa.Column("object_id", sa.UUID(), nullable=True),
        sa.ForeignKeyConstraint(["object_id"], ["object.id"], name=op.f("fk_observation_object_id_object")),
        sa.ForeignKeyConstraint(
            ["session_id"], ["session.id"], name=op.f("fk_observation_session_id_session"), ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_observation")),
        sa.UniqueConstraint("session_id", "symbol", name=op.f("uq_observation_session_id_symbol")),
    )
    op.create_index(op.f("ix_observation_object_id"), "observation", ["object_id"], unique=False)
    op.create_table(
        "decision",
        sa.Column("id", sa.BigInteger(), nullable=False),
        sa.Column("change_set_id", sa.BigInteger(), nullable=False),
        sa.Column("kind", sa.Enum("matched", "absent", "new", "unobserved", name="decision_kind"), nullable=False),
        sa.Column("observation_id", sa.BigInteger(), nullable=True),
        sa.Column("object_id", sa.UUID(), nullable=True),
        sa.Column("visual_distance", sa.Float(), nullable=True),
        sa.Column("travel_distance", sa.Float(), nullable=True),
        sa.Column("cost", sa.Float(), nullable=True),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.ForeignKeyConstraint(
            ["change_set_id"],
            ["change_set.id"],
            name=op.f("fk_decision_change_set_id_change_set"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["object_id"], ["object.id"], name=op.f("fk_decision_object_id_object"), ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["observation_id"],
            ["observation.id"],
            name=op.f("fk_decision_observation_id_observation"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_decision")),
    )
    op.create_index(op.f("ix_decision_change_set_id"), "decision", ["change_set_id"], unique=False)
    op.create_index(op.f("ix_decision_object_id"), "decision", ["object_id"], unique=False)
    op.create_table(
        "position_history",
        sa.Column("object_id", sa.UUID(), nullable=False),
        sa.Column("session_id", sa.UUID(), nullable=False),
        sa.Column("sequence", sa.Integer(), nullable=False),
        sa.Column("state", sa.Enum("present", "absent", "unobserved", name="object_state"), nullable=False),
        sa.Column("x", sa.Float(), nullable=False),
        sa.Column("y", sa.Float(), nullable=False),
        sa.Column("z", sa.Float(), nullable=False),
        sa.Column("observation_id", sa.BigInteger(), nullable=True),
        sa.Column("recorded_at", sa.DateTime(timezone=True), server_default=sa.text("now()"), nullable=False),
        sa.ForeignKeyConstraint(
            ["object_id"],
            ["object.id"],
            name=op.f("fk_position_history_object_id_object"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["observation_id"],
            ["observation.id"],
            name=op.f("fk_position_history_observation_id_observation"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["session.id"],
            name=op.f("fk_position_history_session_id_session"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("object_id", "session_id", name=op.f("pk_position_history")),
    )
    op.create_index(op.f("ix_position_history_session_id"), "position_history", ["session_id"], unique=False)
    op.create_table(
        "view",
        sa.Column("id", sa.BigInteger(), nullable=False),
        sa.Column("observation_id", sa.BigInteger(), nullable=False),
        sa.Column("frame_id", sa.BigInteger(), nullable=False),
        sa.Column("mask_box", postgresql.ARRAY(sa.Integer()), nullable=False),
        sa.Column("mask", sa.LargeBinary(), nullable=False),
        sa.Column("embedding", pgvector.sqlalchemy.vector.VECTOR(), nullable=True),
        sa.Column("embedding_dim", sa.Integer(), nullable=True),
        sa.Column("embedding_model_id", sa.BigInteger(), nullable=True),
        sa.ForeignKeyConstraint(
            ["embedding_model_id"],
            ["embedding_model.id"],
            name=op.f("fk_view_embedding_model_id_embedding_model"),
        ),
        sa.ForeignKeyConstraint(["frame_id"], ["frame.id"], name=op.f("fk_view_frame_id_frame"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(
            ["observation_id"],
            ["observation.id"],
            name=op.f("fk_view_observation_id_observation"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_view")),
        sa.UniqueConstraint("observation_id", "frame_id", name=op.f("uq_view_observation_id_frame_id")),
    )
    op.create_index(op.f("ix_view_frame_id"), "view", ["frame_id"], unique=False)


def downgrade() -> None:
    op.drop_index(op.f("ix_view_frame_id"), table_name="view")
    op.drop_table("view")
    op.drop_index(op.f("ix_position_history_session_id"), table_name="position_history")
    op.drop_table("position_history")
    op.drop_index(op.f("ix_decision_object_id"), table_name="decision")
    op.drop_index(op.f("ix_decision_change_set_id"), table_name="decision")
    op.drop_table("decision")
    op.drop_index(op.f("ix_observation_object_id"), table_name="observation")
    op.drop_table("observation")
    op.drop_index("ix_attribute_object_id_key", table_name="attribute")
    op.drop_index(op.f("ix_attribute_map_id"), table_name="attribute")
    op.drop_index("ix_attribute_cluster_id_key", table_name="attribute")
    op.drop_table("attribute")
    op.drop_index("ix_object_map_id_semantic_label", table_name="object")
    op.drop_index(op.f("ix_object_map_id"), table_name="object")
    op.drop_index(op.f("ix_object_cluster_id"), table_name="object")
    op.drop_table("object")
    op.drop_table("scene_node")
    op.drop_table("scene_edge")
    op.drop_table("frame")
    op.drop_index(op.f("ix_cluster_map_id"), table_name="cluster")
    op.drop_table("cluster")
    op.drop_index(op.f("ix_change_set_map_id"), table_name="change_set")
    op.drop_table("change_set")
    op.drop_index(op.f("ix_session_robot_id"), table_name="session")
    op.drop_index(op.f("ix_session_map_id"), table_name="session")
    op.drop_table("session")
    op.drop_table("api_key")
    op.drop_table("map")
    op.drop_table("robot")
    op.drop_table("embedding_model")
    for name in ENUMS:
        op.execute(f"DROP TYPE IF EXISTS {name}")
    op.execute("DROP EXTENSION IF EXISTS vector")
