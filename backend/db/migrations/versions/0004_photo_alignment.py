"""standing photos of a session, saved photo alignments, and the alignment an analysis used

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15
"""
import sqlalchemy as sa
from alembic import op

from backend.db.models import UTC

revision = '0004'
down_revision = '0003'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'session_photo',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('session_id', sa.Integer(), nullable=False),
        sa.Column('view', sa.String(length=5), nullable=False),
        sa.Column('filename', sa.String(length=255), nullable=False),
        sa.Column('size_bytes', sa.BigInteger(), nullable=False),
        sa.Column('sha256', sa.String(length=64), nullable=False),
        sa.Column('width', sa.Integer(), nullable=False),
        sa.Column('height', sa.Integer(), nullable=False),
        sa.Column('exif_orientation', sa.Integer(), nullable=False),
        sa.Column('roll_deg', sa.Float(), nullable=True),
        sa.Column('facing', sa.String(length=5), nullable=True),
        sa.Column('detection', sa.JSON(), nullable=False),
        sa.Column('points', sa.JSON(), nullable=False),
        sa.Column('problems', sa.JSON(), nullable=False),
        sa.Column('tilts', sa.JSON(), nullable=True),
        sa.Column('uploaded_at', UTC(), nullable=False),
        sa.Column('uploaded_by', sa.Integer(), nullable=True),
        sa.Column('updated_at', UTC(), nullable=False),
        sa.Column('content', sa.LargeBinary(), nullable=True),
        sa.Column('annotated', sa.LargeBinary(), nullable=True),
        sa.ForeignKeyConstraint(['session_id'], ['recording_session.id']),
        sa.ForeignKeyConstraint(['uploaded_by'], ['user_account.id']),
        sa.PrimaryKeyConstraint('id'),
    )
    op.create_index(op.f('ix_session_photo_session_id'), 'session_photo', ['session_id'], unique=False)
    op.create_table(
        'session_alignment',
        sa.Column('id', sa.Integer(), nullable=False),
        sa.Column('session_id', sa.Integer(), nullable=False),
        sa.Column('document', sa.JSON(), nullable=False),
        sa.Column('side_photo_id', sa.Integer(), nullable=True),
        sa.Column('front_photo_id', sa.Integer(), nullable=True),
        sa.Column('created_at', UTC(), nullable=False),
        sa.Column('created_by', sa.Integer(), nullable=True),
        sa.Column('removed_at', UTC(), nullable=True),
        sa.Column('removed_by', sa.Integer(), nullable=True),
        sa.ForeignKeyConstraint(['session_id'], ['recording_session.id']),
        sa.ForeignKeyConstraint(['side_photo_id'], ['session_photo.id']),
        sa.ForeignKeyConstraint(['front_photo_id'], ['session_photo.id']),
        sa.ForeignKeyConstraint(['created_by'], ['user_account.id']),
        sa.ForeignKeyConstraint(['removed_by'], ['user_account.id']),
        sa.PrimaryKeyConstraint('id'),
    )
    op.create_index(op.f('ix_session_alignment_session_id'), 'session_alignment', ['session_id'], unique=False)
    with op.batch_alter_table('analysis', schema=None) as batch_op:
        batch_op.add_column(sa.Column('alignment_id', sa.Integer(), nullable=True))
        batch_op.create_foreign_key('fk_analysis_alignment', 'session_alignment', ['alignment_id'], ['id'])


def downgrade() -> None:
    with op.batch_alter_table('analysis', schema=None) as batch_op:
        batch_op.drop_constraint('fk_analysis_alignment', type_='foreignkey')
        batch_op.drop_column('alignment_id')
    op.drop_index(op.f('ix_session_alignment_session_id'), table_name='session_alignment')
    op.drop_table('session_alignment')
    op.drop_index(op.f('ix_session_photo_session_id'), table_name='session_photo')
    op.drop_table('session_photo')
