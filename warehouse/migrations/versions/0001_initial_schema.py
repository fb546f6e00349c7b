"""initial schema

Revision ID: 0001
Revises: 
Create Date: 2026-12-17 22:13:11.989623
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0001'
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('tokens',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('name', sa.Text(), nullable=False),
    sa.Column('role', sa.Text(), nullable=False),
    sa.Column('token_sha256', sa.Text(), nullable=False),
    sa.Column('created_at', sa.Double(), nullable=False),
    sa.Column('revoked_at', sa.Double(), nullable=True),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_tokens')),
    sa.UniqueConstraint('token_sha256', name=op.f('uq_tokens_token_sha256'))
    )
    op.create_table('users',
    sa.Column('name', sa.Text(), nullable=False),
    sa.Column('password_hash', sa.Text(), nullable=False),
    sa.Column('created_at', sa.Double(), nullable=False),
    sa.PrimaryKeyConstraint('name', name=op.f('pk_users'))
    )
    op.create_table('web_sessions',
    sa.Column('id_sha256', sa.Text(), nullable=False),
    sa.Column('principal', sa.Text(), nullable=False),
    sa.Column('role', sa.Text(), nullable=False),
    sa.Column('csrf', sa.Text(), nullable=False),
    sa.Column('created_at', sa.Double(), nullable=False),
    sa.Column('expires_at', sa.Double(), nullable=False),
    sa.PrimaryKeyConstraint('id_sha256', name=op.f('pk_web_sessions'))
    )
    op.create_table('yards',
    sa.Column('id', sa.Text(), nullable=False),
    sa.Column('name', sa.Text(), nullable=False),
    sa.Column('geojson', sa.Text(), nullable=False),
    sa.Column('origin_lat', sa.Double(), nullable=False),
    sa.Column('origin_lon', sa.Double(), nullable=False),
    sa.Column('dock_lat', sa.Double(), nullable=False),
    sa.Column('dock_lon', sa.Double(), nullable=False),
    sa.Column('created_at', sa.Double(), nullable=False),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_yards'))
    )
    op.create_table('events',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('yard_id', sa.Text(), nullable=False),
    sa.Column('kind', sa.Text(), nullable=False),
    sa.Column('product_id', sa.Text(), nullable=True),
    sa.Column('flight_id', sa.Integer(), nullable=True),
    sa.Column('at', sa.Double(), nullable=False),
    sa.Column('data', sa.Text(), nullable=False),
    sa.ForeignKeyConstraint(['yard_id'], ['yards.id'], name=op.f('fk_events_yard_id_yards')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_events'))
    )
    with op.batch_alter_table('events', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_events_yard_id_id'), ['yard_id', 'id'], unique=False)

    op.create_table('flights',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('yard_id', sa.Text(), nullable=False),
    sa.Column('twin_sha256', sa.Text(), nullable=False),
    sa.Column('drone', sa.Text(), nullable=False),
    sa.Column('received_at', sa.Double(), nullable=False),
    sa.Column('generated_at', sa.Text(), nullable=True),
    sa.Column('started_at', sa.Double(), nullable=False),
    sa.Column('ended_at', sa.Double(), nullable=False),
    sa.Column('products', sa.Integer(), nullable=False),
    sa.Column('relations', sa.Integer(), nullable=False),
    sa.Column('frames_processed', sa.Integer(), nullable=False),
    sa.Column('seen_area', sa.Text(), nullable=True),
    sa.Column('seen_area_m2', sa.Double(), nullable=True),
    sa.Column('moved', sa.Integer(), server_default='0', nullable=False),
    sa.Column('appeared', sa.Integer(), server_default='0', nullable=False),
    sa.Column('missing', sa.Integer(), server_default='0', nullable=False),
    sa.Column('relations_changed', sa.Integer(), server_default='0', nullable=False),
    sa.ForeignKeyConstraint(['yard_id'], ['yards.id'], name=op.f('fk_flights_yard_id_yards')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_flights')),
    sa.UniqueConstraint('yard_id', 'twin_sha256', name=op.f('uq_flights_yard_id_twin_sha256'))
    )
    with op.batch_alter_table('flights', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_flights_yard_id_id'), ['yard_id', 'id'], unique=False)

    op.create_table('products',
    sa.Column('yard_id', sa.Text(), nullable=False),
    sa.Column('product_id', sa.Text(), nullable=False),
    sa.Column('status', sa.Text(), nullable=False),
    sa.Column('verify', sa.Boolean(), nullable=False),
    sa.Column('reasons', sa.Text(), nullable=False),
    sa.Column('lat', sa.Double(), nullable=True),
    sa.Column('lon', sa.Double(), nullable=True),
    sa.Column('x_m', sa.Double(), nullable=True),
    sa.Column('y_m', sa.Double(), nullable=True),
    sa.Column('sigma_m', sa.Double(), nullable=True),
    sa.Column('trust', sa.Double(), nullable=False),
    sa.Column('agreeing_flights', sa.Integer(), nullable=False),
    sa.Column('flights_seen', sa.Integer(), nullable=False),
    sa.Column('first_seen_at', sa.Double(), nullable=False),
    sa.Column('first_flight_id', sa.Integer(), nullable=False),
    sa.Column('first_sortie', sa.Integer(), nullable=True),
    sa.Column('first_waypoint', sa.Integer(), nullable=True),
    sa.Column('last_seen_at', sa.Double(), nullable=False),
    sa.Column('last_flight_id', sa.Integer(), nullable=False),
    sa.Column('last_sortie', sa.Integer(), nullable=True),
    sa.Column('last_waypoint', sa.Integer(), nullable=True),
    sa.Column('version', sa.Integer(), nullable=False),
    sa.ForeignKeyConstraint(['yard_id'], ['yards.id'], name=op.f('fk_products_yard_id_yards')),
    sa.PrimaryKeyConstraint('yard_id', 'product_id', name=op.f('pk_products'))
    )
    with op.batch_alter_table('products', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_products_yard_id_status'), ['yard_id', 'status'], unique=False)
        batch_op.create_index(batch_op.f('ix_products_yard_id_verify'), ['yard_id', 'verify'], unique=False)

    op.create_table('relations',
    sa.Column('yard_id', sa.Text(), nullable=False),
    sa.Column('from_id', sa.Text(), nullable=False),
    sa.Column('to_id', sa.Text(), nullable=False),
    sa.Column('frame', sa.Text(), nullable=False),
    sa.Column('direction', sa.Text(), nullable=False),
    sa.Column('trust', sa.Double(), nullable=False),
    sa.Column('observations', sa.Integer(), nullable=False),
    sa.Column('flight_id', sa.Integer(), nullable=False),
    sa.ForeignKeyConstraint(['yard_id'], ['yards.id'], name=op.f('fk_relations_yard_id_yards')),
    sa.PrimaryKeyConstraint('yard_id', 'from_id', 'to_id', 'frame', name=op.f('pk_relations'))
    )
    with op.batch_alter_table('relations', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_relations_yard_id_to_id'), ['yard_id', 'to_id'], unique=False)

    op.create_table('verifications',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('yard_id', sa.Text(), nullable=False),
    sa.Column('product_id', sa.Text(), nullable=False),
    sa.Column('action', sa.Text(), nullable=False),
    sa.Column('note', sa.Text(), nullable=False),
    sa.Column('lat', sa.Double(), nullable=True),
    sa.Column('lon', sa.Double(), nullable=True),
    sa.Column('by', sa.Text(), nullable=False),
    sa.Column('at', sa.Double(), nullable=False),
    sa.Column('after_flight_id', sa.Integer(), nullable=True),
    sa.Column('superseded_by_flight_id', sa.Integer(), nullable=True),
    sa.ForeignKeyConstraint(['yard_id'], ['yards.id'], name=op.f('fk_verifications_yard_id_yards')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_verifications'))
    )
    with op.batch_alter_table('verifications', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_verifications_yard_id_product_id'), ['yard_id', 'product_id'], unique=False)

    op.create_table('changes',
    sa.Column('id', sa.Integer(), autoincrement=True, nullable=False),
    sa.Column('flight_id', sa.Integer(), nullable=False),
    sa.Column('kind', sa.Text(), nullable=False),
    sa.Column('product_id', sa.Text(), nullable=False),
    sa.Column('data', sa.Text(), nullable=False),
    sa.ForeignKeyConstraint(['flight_id'], ['flights.id'], name=op.f('fk_changes_flight_id_flights')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_changes'))
    )
    with op.batch_alter_table('changes', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_changes_flight_id_kind'), ['flight_id', 'kind'], unique=False)

    op.create_table('flight_relations',
    sa.Column('flight_id', sa.Integer(), nullable=False),
    sa.Column('from_id', sa.Text(), nullable=False),
    sa.Column('to_id', sa.Text(), nullable=False),
    sa.Column('frame', sa.Text(), nullable=False),
    sa.Column('direction', sa.Text(), nullable=False),
    sa.Column('trust', sa.Double(), nullable=False),
    sa.Column('observations', sa.Integer(), nullable=False),
    sa.ForeignKeyConstraint(['flight_id'], ['flights.id'], name=op.f('fk_flight_relations_flight_id_flights')),
    sa.PrimaryKeyConstraint('flight_id', 'from_id', 'to_id', 'frame', 'direction', name=op.f('pk_flight_relations'))
    )
    op.create_table('sightings',
    sa.Column('flight_id', sa.Integer(), nullable=False),
    sa.Column('product_id', sa.Text(), nullable=False),
    sa.Column('yard_id', sa.Text(), nullable=False),
    sa.Column('seen_at', sa.Double(), nullable=False),
    sa.Column('first_seen_at', sa.Double(), nullable=False),
    sa.Column('lat', sa.Double(), nullable=True),
    sa.Column('lon', sa.Double(), nullable=True),
    sa.Column('x_m', sa.Double(), nullable=True),
    sa.Column('y_m', sa.Double(), nullable=True),
    sa.Column('sigma_m', sa.Double(), nullable=True),
    sa.Column('trust', sa.Double(), nullable=False),
    sa.Column('observations', sa.Integer(), nullable=False),
    sa.Column('flag', sa.Text(), nullable=False),
    sa.Column('spread_m', sa.Double(), nullable=True),
    sa.Column('first_sortie', sa.Integer(), nullable=True),
    sa.Column('first_waypoint', sa.Integer(), nullable=True),
    sa.Column('last_sortie', sa.Integer(), nullable=True),
    sa.Column('last_waypoint', sa.Integer(), nullable=True),
    sa.ForeignKeyConstraint(['flight_id'], ['flights.id'], name=op.f('fk_sightings_flight_id_flights')),
    sa.PrimaryKeyConstraint('flight_id', 'product_id', name=op.f('pk_sightings'))
    )
    with op.batch_alter_table('sightings', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_sightings_yard_id_product_id_flight_id'), ['yard_id', 'product_id', 'flight_id'], unique=False)

    op.create_table('twins',
    sa.Column('flight_id', sa.Integer(), nullable=False),
    sa.Column('body_zlib', sa.LargeBinary(), nullable=False),
    sa.ForeignKeyConstraint(['flight_id'], ['flights.id'], name=op.f('fk_twins_flight_id_flights')),
    sa.PrimaryKeyConstraint('flight_id', name=op.f('pk_twins'))
    )


def downgrade() -> None:
    op.drop_table('twins')
    with op.batch_alter_table('sightings', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_sightings_yard_id_product_id_flight_id'))

    op.drop_table('sightings')
    op.drop_table('flight_relations')
    with op.batch_alter_table('changes', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_changes_flight_id_kind'))

    op.drop_table('changes')
    with op.batch_alter_table('verifications', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_verifications_yard_id_product_id'))

    op.drop_table('verifications')
    with op.batch_alter_table('relations', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_relations_yard_id_to_id'))

    op.drop_table('relations')
    with op.batch_alter_table('products', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_products_yard_id_verify'))
        batch_op.drop_index(batch_op.f('ix_products_yard_id_status'))

    op.drop_table('products')
    with op.batch_alter_table('flights', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_flights_yard_id_id'))

    op.drop_table('flights')
    with op.batch_alter_table('events', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_events_yard_id_id'))

    op.drop_table('events')
    op.drop_table('yards')
    op.drop_table('web_sessions')
    op.drop_table('users')
    op.drop_table('tokens')
