"""uploaded files stored in chunks of at most 1 MiB, so that neither storing nor reading one holds the whole
file in memory (issue 15.6); files stored before keep their bytes in upload_file.content

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-25
"""
import sqlalchemy as sa
from alembic import op

revision = '0007'
down_revision = '0006'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        'upload_file_chunk',
        sa.Column('file_id', sa.Integer(), nullable=False),
        sa.Column('seq', sa.Integer(), nullable=False),
        sa.Column('data', sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(['file_id'], ['upload_file.id']),
        sa.PrimaryKeyConstraint('file_id', 'seq'),
    )
    # upload_file.content has been nullable since 0001: new files leave it NULL


def downgrade() -> None:
    # the chunks go back into upload_file.content, one file at a time
    conn = op.get_bind()
    chunk = sa.table('upload_file_chunk', sa.column('file_id', sa.Integer), sa.column('seq', sa.Integer),
                     sa.column('data', sa.LargeBinary))
    upload = sa.table('upload_file', sa.column('id', sa.Integer), sa.column('content', sa.LargeBinary))
    ids = conn.execute(sa.select(chunk.c.file_id).distinct()).scalars().all()
    for file_id in ids:
        parts = conn.execute(sa.select(chunk.c.data).where(chunk.c.file_id == file_id)
                             .order_by(chunk.c.seq)).scalars().all()
        conn.execute(sa.update(upload).where(upload.c.id == file_id).values(content=b"".join(parts)))
    op.drop_table('upload_file_chunk')
