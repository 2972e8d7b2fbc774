"""live captures in the database: their state seen by every API process, their ports held (issue 15.16)

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-25
"""
import sqlalchemy as sa
from alembic import op

from backend.db.models import UTC

revision = '0006'
down_revision = '0005'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'live_capture',
        sa.Column('id', sa.String(length=32), nullable=False),
        sa.Column('clinic_id', sa.Integer(), nullable=False),
        sa.Column('user_id', sa.Integer(), nullable=True),
        sa.Column('patient_id', sa.Integer(), nullable=False),
        sa.Column('side', sa.String(length=10), nullable=False),
        sa.Column('task', sa.String(length=10), nullable=False),
        sa.Column('thigh_id', sa.String(length=40), nullable=False),
        sa.Column('shank_id', sa.String(length=40), nullable=False),
        sa.Column('rate_hz', sa.Integer(), nullable=False),
        sa.Column('kind', sa.String(length=10), nullable=False),
        sa.Column('port', sa.String(length=300), nullable=False),
        sa.Column('port2', sa.String(length=300), nullable=True),
        sa.Column('host', sa.String(length=255), nullable=False),
        sa.Column('directory', sa.String(length=1000), nullable=False),
        sa.Column('state', sa.String(length=12), nullable=False),
        sa.Column('owner', sa.String(length=200), nullable=True),
        sa.Column('heartbeat_at', UTC(), nullable=True),
        sa.Column('started_at', UTC(), nullable=False),
        sa.Column('ended_at', UTC(), nullable=True),
        sa.Column('status', sa.JSON(), nullable=False),
        sa.Column('request', sa.JSON(), nullable=True),
        sa.Column('reply', sa.JSON(), nullable=True),
        sa.Column('session_id', sa.Integer(), nullable=True),
        sa.Column('analysis_id', sa.Integer(), nullable=True),
        sa.Column('error', sa.Text(), nullable=True),
        sa.ForeignKeyConstraint(['clinic_id'], ['clinic.id']),
        sa.ForeignKeyConstraint(['user_id'], ['user_account.id']),
        sa.ForeignKeyConstraint(['patient_id'], ['patient.id']),
        sa.ForeignKeyConstraint(['session_id'], ['recording_session.id']),
        sa.PrimaryKeyConstraint('id'),
    )
    op.create_index('ix_live_capture_clinic_state', 'live_capture', ['clinic_id', 'state'])
    op.create_table(
        'live_port',
        sa.Column('host', sa.String(length=255), nullable=False),
        sa.Column('port', sa.String(length=300), nullable=False),
        sa.Column('capture_id', sa.String(length=32), nullable=False),
        sa.ForeignKeyConstraint(['capture_id'], ['live_capture.id']),
        sa.PrimaryKeyConstraint('host', 'port'),
    )
    op.create_index('ix_live_port_capture_id', 'live_port', ['capture_id'])


def downgrade() -> None:
    op.drop_index('ix_live_port_capture_id', table_name='live_port')
    op.drop_table('live_port')
    op.drop_index('ix_live_capture_clinic_state', table_name='live_capture')
    op.drop_table('live_capture')
