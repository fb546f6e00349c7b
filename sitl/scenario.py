"""Ground truth: steel-bar stacks placed in rows and aisles inside a yard's free area.

Pure placement in the yard's local frame (x east, y north, metres). Geodesy and files
live in `sitl.scenario_io`.

Layout: the rows follow the long axis of the free area's minimum rotated rectangle.
Stacks (bundles of bars) lie with their long axis along the rows, side by side in blocks
of `stacks_per_block` separated by `gap_m`; blocks are separated by forklift aisles of
`aisle_m`; along a row, stacks follow each other end to end with `end_gap_m`. Every slot
whose footprint, grown by `clearance_m`, lies inside the free area is a candidate. The
yard fills as real yards do: block after block in random order, bay after bay along each
block from a random start, with `skip_share` of the slots left empty (forklift gaps).

Each product carries a QR tag on its top face (at the stack's height, at a random in-plane
rotation, somewhere along the stack's long axis) and, on `ring_share` of the products, a
ring marker. `ring_placement` says where: "around" (printed around the tag, concentric with
it; the default), "beside" (the paper's marker, radius 7–15 cm, on its own white disc
label next to the tag, in a random direction, not overlapping it) or "mixed" (each ringed
product one or the other at random). A product's true position is the centre of its ring
marker, since the marker is what marks the position: the tag's centre unless the ring is
beside it. The placement draws come from a random stream of their own, so a yard with
rings around its tags is the same as before placements existed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry
from shapely.prepared import prep

from sitl.errors import ScenarioError

ENVIRONMENTS = ("indoor", "outdoor")
RING_PLACEMENTS = ("around", "beside", "mixed")

# The paper's Tables 2 and 3: product counts per test.
PRESETS: dict[str, tuple[str, int]] = {
    **{f"indoor-{n}": ("indoor", n) for n in (5, 22, 30, 43, 90)},
    **{f"outdoor-{n}": ("outdoor", n) for n in (4, 12, 21, 67, 98)},
}


@dataclass(frozen=True)
class TagSpec:
    """A printed QR label. `size_m` is the side of the symbol itself (its `modules` modules,
    without quiet zone); the white label adds `quiet_zone_modules` all round."""

    size_m: float = 0.20
    modules: int = 25
    quiet_zone_modules: int = 2

    @property
    def version(self) -> int:
        return (self.modules - 17) // 4

    @property
    def module_m(self) -> float:
        return self.size_m / self.modules

    @property
    def label_m(self) -> float:
        """Side of the white square label including the quiet zone."""
        return self.size_m + 2 * self.quiet_zone_modules * self.module_m

    def __post_init__(self) -> None:
        if self.size_m <= 0:
            raise ScenarioError(f"tag size must be positive, got {self.size_m}")
        if self.modules < 21 or (self.modules - 17) % 4 or self.modules > 177:
            raise ScenarioError(f"a QR symbol has 21, 25, ... 177 modules, got {self.modules}")


@dataclass(frozen=True)
class RingSpec:
    """A black ring printed on a white disc label: around the tag, concentric with it, or
    on a label of its own beside the tag. `radius_m` is the radius of the stroke's centre
    line, `width_m` its width."""

    radius_m: float = 0.18
    width_m: float = 0.02

    @property
    def label_radius_m(self) -> float:
        return self.radius_m + self.width_m / 2 + 0.015

    @classmethod
    def for_tag(cls, tag: TagSpec) -> RingSpec:
        """The default ring scaled to a tag: radius 0.9 and width 0.1 of the symbol's side."""
        return cls(radius_m=round(0.9 * tag.size_m, 6), width_m=round(0.1 * tag.size_m, 6))

    @classmethod
    def beside(cls) -> RingSpec:
        """The marker stuck beside a tag: radius 0.10 m, mid-way in the paper's 7–15 cm, and a
        2 cm stroke (≥ 8 px at the planner's altitude even on the lowest stacks)."""
        return cls(radius_m=0.10, width_m=0.02)


@dataclass(frozen=True)
class LayoutSpec:
    """The knobs of the placement. Lengths in metres, angles in degrees."""

    stack_length_m: float = 6.0
    stack_width_m: float = 1.2
    min_height_m: float = 0.3
    max_height_m: float = 1.5
    gap_m: float = 0.5
    end_gap_m: float = 1.0
    aisle_m: float = 4.0
    stacks_per_block: int = 4
    clearance_m: float = 0.5
    jitter_m: float = 0.08
    yaw_jitter_deg: float = 1.5
    tag_offset_max_m: float = 1.5
    skip_share: float = 0.15
    ring_share: float = 0.7
    tag: TagSpec = field(default_factory=TagSpec)
    ring: RingSpec = field(default_factory=RingSpec)
    ring_placement: str = "around"
    beside_ring: RingSpec = field(default_factory=RingSpec.beside)
    beside_gap_m: float = 0.03  # white space between the tag's label and the marker's disc

    def __post_init__(self) -> None:
        if self.stack_length_m <= 0 or self.stack_width_m <= 0:
            raise ScenarioError("stack length and width must be positive")
        if not 0 < self.min_height_m <= self.max_height_m:
            raise ScenarioError("stack heights must satisfy 0 < min_height_m <= max_height_m")
        if not 0.0 <= self.ring_share <= 1.0:
            raise ScenarioError(f"ring share must lie in [0, 1], got {self.ring_share}")
        if self.stacks_per_block < 1:
            raise ScenarioError("stacks_per_block must be at least 1")
        if self.min_gap_m < 0.05:
            raise ScenarioError("gaps must exceed the worst-case placement jitter by 5 cm")
        inner_m = self.ring.radius_m - self.ring.width_m / 2
        if inner_m < self.tag.size_m * math.sqrt(0.5) + self.tag.module_m:
            raise ScenarioError(f"a ring of radius {self.ring.radius_m} m cuts into the {self.tag.size_m} m tag")
        half_label = max(self.tag.label_m * math.sqrt(0.5), self.ring.label_radius_m)
        if 2 * half_label > self.stack_width_m:
            raise ScenarioError("the tag label does not fit on the stack's top face")
        if self.ring_placement not in RING_PLACEMENTS:
            raise ScenarioError(f"ring placement must be one of {RING_PLACEMENTS}, got {self.ring_placement!r}")
        if self.ring_placement != "around":
            if self.beside_gap_m < 0:
                raise ScenarioError(f"the gap beside the tag must be ≥ 0, got {self.beside_gap_m}")
            reach_m = self.beside_distance_m + self.beside_ring.label_radius_m
            if 2 * reach_m > self.stack_width_m or self.tag_offset_m + reach_m > self.stack_length_m / 2:
                raise ScenarioError(f"a {self.beside_ring.radius_m} m ring beside the {self.tag.size_m} m tag "
                                    "does not fit on the stack's top face")

    @property
    def tag_offset_m(self) -> float:
        """The largest distance of a tag from the middle of its stack, along the stack."""
        return min(self.tag_offset_max_m, self.stack_length_m / 2 - 0.5)

    @property
    def beside_distance_m(self) -> float:
        """Centre-to-centre distance of a ring beside its tag: the disc just clears the
        square label whatever their rotations (its half-diagonal), plus `beside_gap_m`."""
        return self.tag.label_m * math.sqrt(0.5) + self.beside_ring.label_radius_m + self.beside_gap_m

    @property
    def min_gap_m(self) -> float:
        """The smallest gap two neighbouring stacks can end up with after jitter.

        Each stack may shift by `jitter_m` and turn by `yaw_jitter_deg`, which swings its
        ends sideways by half its length times the sine of that angle.
        """
        swing_m = self.stack_length_m / 2 * math.sin(math.radians(self.yaw_jitter_deg))
        return min(self.gap_m, self.end_gap_m) - 2 * (self.jitter_m + swing_m)


@dataclass(frozen=True)
class Product:
    """One stack of bars with its tag. Positions in the yard's local frame (metres).

    `x_m, y_m` is the product's true position: the centre of its ring marker, which is the
    tag's centre unless the ring lies beside the tag (`ring_placement` "beside"); then the
    tag's centre is `tag_x_m, tag_y_m`. Tag and ring lie on the top face at `height_m`.
    `axis_deg` is the stack's long axis and `tag_rotation_deg` the direction of the tag's top
    edge normal, both in degrees clockwise from north.
    """

    id: str
    x_m: float
    y_m: float
    stack_x_m: float
    stack_y_m: float
    axis_deg: float
    length_m: float
    width_m: float
    height_m: float
    tag_rotation_deg: float
    has_ring: bool
    ring_placement: str = "around"  # "around" | "beside"; meaningful only with has_ring
    tag_x_m: float | None = None  # None: the tag's centre is (x_m, y_m)
    tag_y_m: float | None = None

    def __post_init__(self) -> None:
        if self.ring_placement not in ("around", "beside"):
            raise ScenarioError(f"{self.id}: a ring lies 'around' or 'beside' its tag, got {self.ring_placement!r}")
        if (self.tag_x_m is None) != (self.tag_y_m is None):
            raise ScenarioError(f"{self.id}: the tag's centre needs both tag_x_m and tag_y_m")

    @property
    def ring_beside(self) -> bool:
        return self.has_ring and self.ring_placement == "beside"

    @property
    def tag_xy_m(self) -> tuple[float, float]:
        """The centre of the tag's symbol."""
        if self.tag_x_m is None or self.tag_y_m is None:
            return self.x_m, self.y_m
        return self.tag_x_m, self.tag_y_m

    def footprint(self) -> Polygon:
        return Polygon(stack_corners_m(self))


@dataclass(frozen=True)
class Scenario:
    """A yard's ground truth: the products, the tag and ring geometry, and where it lies."""

    products: tuple[Product, ...]
    environment: str
    seed: int
    tag: TagSpec = field(default_factory=TagSpec)
    ring: RingSpec = field(default_factory=RingSpec)
    origin_lat: float = 0.0
    origin_lon: float = 0.0
    preset: str | None = None
    ring_placement: str = "around"
    beside_ring: RingSpec = field(default_factory=RingSpec.beside)

    def __post_init__(self) -> None:
        if self.environment not in ENVIRONMENTS:
            raise ScenarioError(f"environment must be one of {ENVIRONMENTS}, got {self.environment!r}")
        if self.ring_placement not in RING_PLACEMENTS:
            raise ScenarioError(f"ring placement must be one of {RING_PLACEMENTS}, got {self.ring_placement!r}")

    def ring_of(self, p: Product) -> RingSpec | None:
        """The ring product `p` carries: `ring` around its tag, `beside_ring` beside it, or None."""
        if not p.has_ring:
            return None
        return self.beside_ring if p.ring_placement == "beside" else self.ring

    def by_id(self) -> dict[str, Product]:
        return {p.id: p for p in self.products}

    def with_origin(self, lat: float, lon: float) -> Scenario:
        return replace(self, origin_lat=lat, origin_lon=lon)


def axis_unit(axis_deg: float) -> tuple[float, float]:
    """(east, north) unit vector of a direction given in degrees clockwise from north."""
    a = math.radians(axis_deg)
    return math.sin(a), math.cos(a)


def stack_corners_m(p: Product) -> np.ndarray:
    """The 4 (x, y) corners of the stack's footprint, counter-clockwise."""
    ux, uy = axis_unit(p.axis_deg)
    vx, vy = -uy, ux  # left of the axis
    hl, hw = p.length_m / 2, p.width_m / 2
    c = np.array([p.stack_x_m, p.stack_y_m])
    u, v = np.array([ux, uy]), np.array([vx, vy])
    return np.array([c - hl * u - hw * v, c + hl * u - hw * v, c + hl * u + hw * v, c - hl * u + hw * v])


def tag_corners_m(p: Product, size_m: float) -> np.ndarray:
    """The (x, y) corners of a square of side `size_m` centred on the tag, in the order
    top-left, top-right, bottom-right, bottom-left of the printed label."""
    return square_corners_m(p.tag_xy_m, p.tag_rotation_deg, size_m)


def ring_corners_m(p: Product, size_m: float) -> np.ndarray:
    """`tag_corners_m` of a square of side `size_m` centred on the product's ring marker
    (its true position), turned as the tag."""
    return square_corners_m((p.x_m, p.y_m), p.tag_rotation_deg, size_m)


def square_corners_m(centre_m: tuple[float, float], rotation_deg: float, size_m: float) -> np.ndarray:
    """The (x, y) corners of a square of side `size_m` about `centre_m` whose "up" points to
    `rotation_deg`: top-left, top-right, bottom-right, bottom-left."""
    ux, uy = axis_unit(rotation_deg)  # the label's "up"
    rx, ry = uy, -ux  # the label's "right" (clockwise from up)
    h = size_m / 2
    c = np.array(centre_m, float)
    up, right = np.array([ux, uy]), np.array([rx, ry])
    return np.array([c + h * (up - right), c + h * (up + right), c + h * (right - up), c - h * (up + right)])


def row_axis_deg(free_area: BaseGeometry) -> float:
    """Direction (clockwise from north, in [0, 180)) of the free area's long axis."""
    rect = shapely.minimum_rotated_rectangle(free_area)
    xy = np.asarray(rect.exterior.coords)[:4]
    edges = np.diff(np.vstack([xy, xy[:1]]), axis=0)
    e = edges[int(np.argmax(np.hypot(edges[:, 0], edges[:, 1])))]
    return math.degrees(math.atan2(e[0], e[1])) % 180.0


def candidate_slots(free_area: BaseGeometry, spec: LayoutSpec) -> list[tuple[float, float, float, int, int]]:
    """Every slot (centre x, centre y, axis_deg, block, bay) whose grown footprint lies in the
    free area. A block is a row of stacks between two aisles; a bay is the group of
    `stacks_per_block` stacks side by side at one position along that row."""
    axis = row_axis_deg(free_area)
    ux, uy = axis_unit(axis)
    vx, vy = -uy, ux
    coords = np.asarray(shapely.get_coordinates(free_area))
    us, vs = coords @ np.array([ux, uy]), coords @ np.array([vx, vy])
    step_u = spec.stack_length_m + spec.end_gap_m
    block_w = spec.stacks_per_block * spec.stack_width_m + (spec.stacks_per_block - 1) * spec.gap_m
    step_block = block_w + spec.aisle_m
    grow = spec.clearance_m + spec.jitter_m + spec.stack_length_m * math.radians(spec.yaw_jitter_deg)
    prepared = prep(free_area)
    slots = []
    u0 = us.min() + spec.clearance_m + spec.stack_length_m / 2
    v0 = vs.min() + spec.clearance_m + spec.stack_width_m / 2
    n_u = int((us.max() - u0) // step_u) + 1
    n_block = int((vs.max() - v0) // step_block) + 1
    for b in range(n_block):
        for k in range(spec.stacks_per_block):
            v = v0 + b * step_block + k * (spec.stack_width_m + spec.gap_m)
            for i in range(n_u):
                u = u0 + i * step_u
                x, y = u * ux + v * vx, u * uy + v * vy
                proto = Product("", x, y, x, y, axis, spec.stack_length_m, spec.stack_width_m, 1.0, 0.0, False)
                if prepared.contains(proto.footprint().buffer(grow, join_style="mitre")):
                    slots.append((x, y, axis, b, i))
    return slots


def fill_order(slots: list[tuple[float, float, float, int, int]], n: int, skip_share: float,
               rng: np.random.Generator) -> list[int]:
    """Indices of `n` slots, filled the way a yard fills: block after block (in random order),
    bay after bay along each block from a random start, each slot left empty with
    probability `skip_share`; a second pass fills the gaps if the yard runs short."""
    by_block: dict[int, dict[int, list[int]]] = {}
    for k, (_, _, _, b, i) in enumerate(slots):
        by_block.setdefault(b, {}).setdefault(i, []).append(k)
    order = []
    for b in rng.permutation(sorted(by_block)):
        bays = sorted(by_block[int(b)])
        start = int(rng.integers(0, len(bays)))
        for i in bays[start:] + bays[:start]:
            order.extend(by_block[int(b)][i])
    keep = rng.random(len(order)) >= skip_share
    first = [k for k, ok in zip(order, keep) if ok]
    rest = [k for k, ok in zip(order, keep) if not ok]
    return sorted((first + rest)[:n])


def product_ids(n: int, rng: np.random.Generator) -> list[str]:
    """`n` distinct IDs like SB-000123, drawn without replacement."""
    return [f"SB-{k:06d}" for k in rng.choice(1_000_000, size=n, replace=False)]


def place_products(free_area: BaseGeometry, n_products: int, seed: int,
                   spec: LayoutSpec = LayoutSpec(), environment: str = "outdoor",
                   preset: str | None = None) -> Scenario:
    """Place `n_products` stacks in rows and aisles inside `free_area` (local metres).

    Deterministic under `seed`. Raises ScenarioError if the area has fewer slots than products.
    """
    if n_products < 1:
        raise ScenarioError(f"need at least one product, got {n_products}")
    if free_area.is_empty or free_area.area <= 0:
        raise ScenarioError("the yard has no free area")
    slots = candidate_slots(free_area, spec)
    if len(slots) < n_products:
        raise ScenarioError(f"the yard's free area holds {len(slots)} stacks, {n_products} requested")
    rng = np.random.default_rng(seed)
    chosen = fill_order(slots, n_products, spec.skip_share, rng)
    ids = product_ids(n_products, rng)
    rings_rng = np.random.default_rng([seed, 0xB5])  # its own stream: "around" yards stay as they were
    products = []
    for pid, k in zip(ids, chosen):
        sx, sy, axis = slots[k][:3]
        sx += rng.uniform(-spec.jitter_m, spec.jitter_m)
        sy += rng.uniform(-spec.jitter_m, spec.jitter_m)
        axis = (axis + rng.uniform(-spec.yaw_jitter_deg, spec.yaw_jitter_deg)) % 360.0
        ux, uy = axis_unit(axis)
        offset = rng.uniform(-1, 1) * min(spec.tag_offset_max_m, spec.stack_length_m / 2 - 0.5)
        product = Product(
            id=pid,
            x_m=float(sx + offset * ux),
            y_m=float(sy + offset * uy),
            stack_x_m=float(sx),
            stack_y_m=float(sy),
            axis_deg=float(axis),
            length_m=spec.stack_length_m,
            width_m=spec.stack_width_m,
            height_m=float(rng.uniform(spec.min_height_m, spec.max_height_m)),
            tag_rotation_deg=float(rng.uniform(0.0, 360.0)),
            has_ring=bool(rng.random() < spec.ring_share),
        )
        products.append(placed_ring(product, spec, rings_rng))
    return Scenario(products=tuple(products), environment=environment, seed=seed, tag=spec.tag,
                    ring=spec.ring, preset=preset, ring_placement=spec.ring_placement, beside_ring=spec.beside_ring)


def placed_ring(p: Product, spec: LayoutSpec, rng: np.random.Generator) -> Product:
    """`p` (its tag placed, its position the tag's centre) with its ring placed as
    `spec.ring_placement` says: beside the tag, `spec.beside_distance_m` away in a random
    direction (where it marks the product's position), or around it (unchanged).

    Two draws per product whatever the placement, so the products of a "mixed" yard get the
    same directions as in a "beside" one.
    """
    beside_draw, bearing_deg = float(rng.random()), float(rng.uniform(0.0, 360.0))
    beside = spec.ring_placement == "beside" or (spec.ring_placement == "mixed" and beside_draw < 0.5)
    if not (p.has_ring and beside):
        return p
    ex, ny = axis_unit(bearing_deg)
    d = spec.beside_distance_m
    return replace(p, x_m=p.x_m + d * ex, y_m=p.y_m + d * ny, ring_placement="beside", tag_x_m=p.x_m, tag_y_m=p.y_m)


def preset_counts(name: str) -> tuple[str, int]:
    """(environment, product count) of a named preset such as 'indoor-22'."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ScenarioError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") from None
