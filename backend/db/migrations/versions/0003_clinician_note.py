"""the clinician's free-text note on a session (shown on the report)

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-14
"""
import sqlalchemy as sa
from alembic import op

revision = '0003'
down_revision = '0002'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('recording_session', schema=None) as batch_op:
        batch_op.add_column(sa.Column('clinician_note', sa.Text(), server_default='', nullable=False))


def downgrade() -> None:
    with op.batch_alter_table('recording_session', schema=None) as batch_op:
        batch_op.drop_column('clinician_note')
