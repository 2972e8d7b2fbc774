"""repetitions / strides of an analysis, and the clinician's exclusions

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14
"""
import sqlalchemy as sa
from alembic import op

revision = '0002'
down_revision = '0001'
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table('analysis', schema=None) as batch_op:
        batch_op.add_column(sa.Column('cycles', sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column('excluded_cycles', sa.JSON(), server_default='[]', nullable=False))


def downgrade() -> None:
    with op.batch_alter_table('analysis', schema=None) as batch_op:
        batch_op.drop_column('excluded_cycles')
        batch_op.drop_column('cycles')
