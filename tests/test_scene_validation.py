"""Bad scenes raise ValidationError naming the field, the value and what is allowed."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from granular.boundaries import Boundary, PlaneWall
from granular.errors import ValidationError
from granular.rules import CollisionRule, ConstantRestitution, ElasticBelow, TCModel, ViscoelasticRestitution
from granular.scene import (
    Box, Cylinder, GivenInitial, RandomInitial, Restitution, SawtoothDrive, Scene,
    SinusoidalDrive, Species, Stabilisers, StaticBase, paper_scene,
)

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

PAPER = paper_scene()
PAPER_DICT = PAPER.to_dict()

not_a_number = st.sampled_from([float("nan"), float("inf"), -float("inf"), "0.1", None, True, [1.0]])
non_positive = st.one_of(st.floats(max_value=0.0, allow_nan=False), not_a_number)
negative = st.one_of(st.floats(max_value=-1e-300, allow_nan=False, allow_infinity=False), not_a_number)
not_unit = st.one_of(st.floats(min_value=1.0, exclude_min=True, allow_nan=False),
                     st.floats(max_value=0.0, exclude_max=True, allow_nan=False), not_a_number)


def raises_on(d: dict, field: str) -> ValidationError:
    with pytest.raises(ValidationError) as info:
        Scene.from_dict(d)
    msg = str(info.value)
    assert field in msg, (field, msg)
    assert info.value.field.startswith(field), (field, info.value.field)
    assert "is invalid" in msg
    return info.value


def mutate(fn) -> dict:
    d = copy.deepcopy(PAPER_DICT)
    fn(d)
    return d


def small_box_scene(**kw) -> Scene:
    base = dict(species=[Species("a", 1.0, 10, mass=1.0)], restitution=Restitution.uniform(1),
                container=Box((10.0, 10.0, 10.0)), gravity=(0.0, 0.0, 0.0))
    base.update(kw)
    return Scene(**base)


# --------------------------------------------------------------------------- species

@SETTINGS
@given(i=st.integers(0, 1), value=non_positive)
def test_bad_diameter(i, value):
    d = mutate(lambda d: d["species"][i].__setitem__("diameter", value))
    raises_on(d, f"species[{i}].diameter")


@SETTINGS
@given(value=non_positive.filter(lambda v: v is not None))  # None = not given
def test_bad_mass_and_density(value):
    raises_on(mutate(lambda d: d["species"][1].__setitem__("mass", value)), "species[1].mass")
    raises_on(mutate(lambda d: d["species"][0].__setitem__("density", value)), "species[0].density")


@SETTINGS
@given(i=st.integers(0, 1), value=st.one_of(st.integers(max_value=-1), st.floats(allow_nan=True),
                                            st.just("3"), st.just(True)))
def test_bad_count(i, value):
    raises_on(mutate(lambda d: d["species"][i].__setitem__("count", value)), f"species[{i}].count")


def test_mass_both_or_neither():
    e = raises_on(mutate(lambda d: d["species"][0].__setitem__("mass", 1e-3)), "species[0].mass")
    assert "both" in str(e)
    e = raises_on(mutate(lambda d: d["species"][0].pop("density")), "species[0].mass")
    assert "neither" in str(e)
    with pytest.raises(ValidationError, match="Species.mass"):
        Species("a", 1.0, 1)
    with pytest.raises(ValidationError, match="Species.mass"):
        Species("a", 1.0, 1, mass=1.0, density=1.0)


def test_direct_construction_names_class_field():
    with pytest.raises(ValidationError, match=r"Species\.diameter = 0\.0"):
        Species("a", 0.0, 1, mass=1.0)
    with pytest.raises(ValidationError, match=r"Species\.name"):
        Species("", 1.0, 1, mass=1.0)
    with pytest.raises(ValidationError, match=r"Cylinder\.radius = -1"):
        Cylinder(-1)
    with pytest.raises(ValidationError, match=r"Box\.lengths\[2\]"):
        Box((1.0, 1.0, float("nan")))
    with pytest.raises(ValidationError, match=r"Box\.periodic\[1\]"):
        Box((1.0, 1.0, 1.0), (True, 2, True))
    with pytest.raises(ValidationError, match=r"SawtoothDrive\.phase"):
        SawtoothDrive(1e-3, 50.0, phase=1.0)
    with pytest.raises(ValidationError, match=r"SinusoidalDrive\.tolerance"):
        SinusoidalDrive(1e-3, 50.0, tolerance=0.0)
    with pytest.raises(ValidationError, match=r"Stabilisers\.wall_speed"):
        Stabilisers(wall_speed=-1.0)
    with pytest.raises(ValidationError, match=r"RandomInitial\.seed"):
        RandomInitial(seed=-1)
    with pytest.raises(ValidationError, match=r"Restitution\.pair\[0\]\[1\]"):
        Restitution(pair=[[0.9, 0.8], [0.7, 0.9]], wall=[0.5, 0.5], base=[0.5, 0.5])


def test_zero_total_count_and_zero_species_count():
    assert paper_scene(n2=0).n_particles == 525
    with pytest.raises(ValidationError, match="at least one particle"):
        paper_scene(n1=0, n2=0)


def test_duplicate_species_name():
    d = mutate(lambda d: d["species"][1].__setitem__("name", d["species"][0]["name"]))
    raises_on(d, "species[1].name")


# --------------------------------------------------------------------------- restitution

@SETTINGS
@given(i=st.integers(0, 1), j=st.integers(0, 1), value=not_unit)
def test_pair_out_of_range(i, j, value):
    def f(d):
        d["restitution"]["pair"][i][j] = value
        d["restitution"]["pair"][j][i] = value
    a, b = sorted((i, j))
    raises_on(mutate(f), f"restitution.pair[{a}][{b}]")


@SETTINGS
@given(x=st.floats(0, 1), y=st.floats(0, 1))
def test_pair_not_symmetric(x, y):
    if abs(x - y) <= 1e-12:
        return
    def f(d):
        d["restitution"]["pair"][0][1] = x
        d["restitution"]["pair"][1][0] = y
    e = raises_on(mutate(f), "restitution.pair[0][1]")
    assert "symmetric" in str(e)


@pytest.mark.parametrize("pair,field", [
    ([[0.9, 0.9]], "restitution.pair[0]"), ([[0.9, 0.9], [0.9]], "restitution.pair[1]"),
    ([0.9, 0.9], "restitution.pair"), (0.9, "restitution.pair"), ([], "restitution.pair"),
    # a consistent S x S matrix whose size differs from wall/base (and from the 2 species)
    ([[0.9]], "restitution.wall"), ([[0.9] * 3] * 3, "restitution.wall"),
])
def test_pair_wrong_shape(pair, field):
    raises_on(mutate(lambda d: d["restitution"].__setitem__("pair", pair)), field)


def test_restitution_size_differs_from_species():
    three = Restitution.uniform(3)
    with pytest.raises(ValidationError, match=r"^restitution\.pair = .*2 x 2"):
        PAPER.evolve(restitution=three)


@SETTINGS
@given(key=st.sampled_from(["wall", "base"]), k=st.integers(0, 1), value=not_unit)
def test_wall_base_out_of_range(key, k, value):
    raises_on(mutate(lambda d: d["restitution"][key].__setitem__(k, value)), f"restitution.{key}[{k}]")


@SETTINGS
@given(key=st.sampled_from(["wall", "base"]), n=st.sampled_from([1, 3, 4]))
def test_wall_base_not_one_per_species(key, n):
    e = raises_on(mutate(lambda d: d["restitution"].__setitem__(key, [0.5] * n)), f"restitution.{key}")
    assert "one coefficient per species" in str(e)


# --------------------------------------------------------------------------- gravity, container, base

@SETTINGS
@given(k=st.integers(0, 2), value=st.sampled_from([float("nan"), float("inf"), -float("inf"), "g"]))
def test_gravity_not_finite(k, value):
    raises_on(mutate(lambda d: d["gravity"].__setitem__(k, value)), f"gravity[{k}]")


@SETTINGS
@given(k=st.integers(0, 1), value=st.floats(allow_nan=False, allow_infinity=False).filter(lambda v: v != 0))
def test_gravity_off_axis_in_cylinder(k, value):
    e = raises_on(mutate(lambda d: d["gravity"].__setitem__(k, value)), "gravity")
    assert "axis" in str(e)


def test_gravity_wrong_length():
    raises_on(mutate(lambda d: d.__setitem__("gravity", [0.0, -9.81])), "gravity")


@SETTINGS
@given(value=non_positive)
def test_bad_radius(value):
    raises_on(mutate(lambda d: d["container"].__setitem__("radius", value)), "container.radius")


def test_cylinder_narrower_than_a_sphere():
    raises_on(mutate(lambda d: d["container"].__setitem__("radius", 0.002)), "container.radius")


@SETTINGS
@given(k=st.integers(0, 2), value=non_positive)
def test_bad_box_lengths(k, value):
    lengths = [10.0, 10.0, 10.0]
    lengths[k] = value
    d = small_box_scene().to_dict()
    d["container"]["lengths"] = lengths
    raises_on(d, f"container.lengths[{k}]")


@SETTINGS
@given(k=st.integers(0, 2), frac=st.floats(0.34, 2.99))
def test_periodic_box_smaller_than_three_diameters(k, frac):
    lengths = [10.0, 10.0, 10.0]
    lengths[k] = frac * 1.0
    with pytest.raises(ValidationError) as info:
        small_box_scene(species=[Species("a", 1.0, 1, mass=1.0)], container=Box(lengths))
    assert info.value.field == f"container.lengths[{k}]"
    assert "3 x the largest diameter" in str(info.value)


@pytest.mark.parametrize("base", [SawtoothDrive(1e-3, 50.0), SinusoidalDrive(1e-3, 50.0), StaticBase()])
def test_base_with_periodic_z(base):
    with pytest.raises(ValidationError, match=r"^base = ") as info:
        small_box_scene(base=base, container=Box((10.0, 10.0, 10.0), (True, True, True)))
    assert "periodic" in str(info.value)
    # fine once z is walled
    small_box_scene(base=base, container=Box((10.0, 10.0, 10.0), (True, True, False)))


@SETTINGS
@given(key=st.sampled_from(["amplitude", "frequency"]), value=non_positive)
def test_bad_drive(key, value):
    raises_on(mutate(lambda d: d["base"].__setitem__(key, value)), f"base.{key}")


@SETTINGS
@given(value=st.one_of(st.floats(min_value=1.0), st.floats(max_value=0.0, exclude_max=True), not_a_number))
def test_bad_phase(value):
    raises_on(mutate(lambda d: d["base"].__setitem__("phase", value)), "base.phase")


@SETTINGS
@given(key=st.sampled_from(["wall_speed", "base_rest_speed"]), value=st.one_of(non_positive.filter(
    lambda v: v is not None), st.just(True)))
def test_bad_stabilisers(key, value):
    raises_on(mutate(lambda d: d["stabilisers"].__setitem__(key, value)), f"stabilisers.{key}")


# --------------------------------------------------------------------------- initial

@SETTINGS
@given(value=st.one_of(st.integers(max_value=-1), st.floats(), st.just("1")))
def test_bad_seed(value):
    raises_on(mutate(lambda d: d["initial"].__setitem__("seed", value)), "initial.seed")


@SETTINGS
@given(value=negative)
def test_bad_speed(value):
    raises_on(mutate(lambda d: d["initial"].__setitem__("speed", value)), "initial.speed")


def test_bad_placement_suggests():
    e = raises_on(mutate(lambda d: d["initial"].__setitem__("placement", "latice")), "initial.placement")
    assert "did you mean 'lattice'" in str(e)


def test_fill_height_below_base():
    e = raises_on(mutate(lambda d: d["initial"].__setitem__("fill_height", 0.001)), "initial.fill_height")
    assert "base top" in str(e)


def test_too_many_particles_random():
    # 795 particles below 7.6 mm: fill packing fraction ~0.32 > 0.3
    with pytest.raises(ValidationError) as info:
        PAPER.evolve(initial=RandomInitial(fill_height=0.0075, placement="random"))
    msg = str(info.value)
    assert info.value.field == "initial.placement"
    assert "0.3" in msg and "795" in msg and "lattice" in msg
    # the lattice takes them
    pos, _ = PAPER.evolve(initial=RandomInitial(fill_height=0.0075, placement="lattice")).initial_state()
    assert pos.shape == (795, 3)


@SETTINGS
@given(eta=st.floats(0.71, 5.0), placement=st.sampled_from(["auto", "lattice"]))
def test_too_many_particles_lattice(eta, placement):
    n = 1000
    L = (n * math.pi / 6 / eta) ** (1 / 3)
    with pytest.raises(ValidationError) as info:
        small_box_scene(species=[Species("a", 1.0, n, mass=1.0)], container=Box((L, L, L)),
                        initial=RandomInitial(placement=placement))
    assert info.value.field == "initial.placement"
    assert "0.7" in str(info.value)


def _given_scene(pos, vel=None, **kw):
    vel = np.zeros_like(pos) if vel is None else vel
    return PAPER.evolve(initial=GivenInitial(pos, vel), **kw)


@SETTINGS
@given(data=st.data())
def test_given_overlap_names_pair(data):
    pos, vel = PAPER.initial_state()
    i, j = sorted(data.draw(st.lists(st.integers(0, PAPER.n_particles - 1), min_size=2, max_size=2,
                                     unique=True)))
    frac = data.draw(st.floats(0.0, 0.99))
    contact = PAPER.radii[i] + PAPER.radii[j]
    pos = pos.copy()
    # j sits next to i; make room by moving everyone else far away first is unnecessary:
    # place the pair high above the others
    pos[i] = [0.0, 0.0, 0.5]
    pos[j] = [frac * contact, 0.0, 0.5]
    with pytest.raises(ValidationError) as info:
        _given_scene(pos, vel)
    msg = str(info.value)
    assert info.value.field == "initial.positions"
    assert f"particles {i} and {j}" in msg and "contact distance" in msg


@SETTINGS
@given(data=st.data())
def test_given_outside_cylinder(data):
    pos, vel = PAPER.initial_state()
    k = data.draw(st.integers(0, PAPER.n_particles - 1))
    how = data.draw(st.sampled_from(["radial", "below"]))
    pos = pos.copy()
    if how == "radial":
        pos[k] = [0.0725 - PAPER.radii[k] * data.draw(st.floats(-2.0, 0.99)), 0.0, 0.5]
    else:
        pos[k] = [0.0, 0.0, 1.74e-3 + PAPER.radii[k] * data.draw(st.floats(-2.0, 0.99))]
    with pytest.raises(ValidationError) as info:
        _given_scene(pos, vel)
    assert info.value.field == f"initial.positions[{k}]"
    assert f"particle {k}" in str(info.value)


def test_given_cylinder_without_base_z_unrestricted():
    pos, vel = PAPER.initial_state()
    pos = pos.copy()
    pos[:, 2] -= 1.0
    _given_scene(pos, vel, base=None)


@SETTINGS
@given(data=st.data())
def test_given_outside_box(data):
    sc = small_box_scene(container=Box((10.0, 10.0, 10.0), (True, False, False)), base=StaticBase())
    pos, vel = sc.initial_state()
    k = data.draw(st.integers(0, sc.n_particles - 1))
    ax = data.draw(st.integers(0, 2))
    pos = pos.copy()
    pos[k, ax] = data.draw(st.sampled_from([-0.1, 10.0, 10.2] if ax == 0 else [0.2, 9.8, -1.0, 11.0]))
    with pytest.raises(ValidationError) as info:
        sc.evolve(initial=GivenInitial(pos, vel))
    assert info.value.field == f"initial.positions[{k}]"


@SETTINGS
@given(k=st.integers(0, 9), c=st.integers(0, 2), which=st.sampled_from(["positions", "velocities"]),
       value=st.sampled_from([float("nan"), float("inf"), -float("inf")]))
def test_given_not_finite(k, c, which, value):
    sc = small_box_scene()
    pos, vel = sc.initial_state()
    arrays = {"positions": pos.copy(), "velocities": vel.copy()}
    arrays[which][k, c] = value
    d = sc.to_dict()
    d["initial"] = {"type": "GivenInitial", "positions": arrays["positions"].tolist(),
                    "velocities": arrays["velocities"].tolist()}
    raises_on(d, f"initial.{which}[{k}]")


@pytest.mark.parametrize("shape_p,shape_v,field", [
    ((9, 3), (9, 3), "initial.positions"),
    ((10, 2), (10, 3), "initial.positions"),
    ((10, 3), (10, 2), "initial.velocities"),
    ((10, 3), (9, 3), "initial.velocities"),
    ((30,), (30,), "initial.positions"),
])
def test_given_wrong_shapes(shape_p, shape_v, field):
    d = small_box_scene().to_dict()
    d["initial"] = {"type": "GivenInitial", "positions": np.ones(shape_p).tolist(),
                    "velocities": np.ones(shape_v).tolist()}
    raises_on(d, field)


def test_given_arrays_are_read_only_and_hashable():
    pos, vel = PAPER.initial_state()
    gi = GivenInitial(pos, vel)
    assert not gi.positions.flags.writeable
    with pytest.raises(ValueError):
        gi.positions[0, 0] = 1.0
    assert gi.positions.dtype == np.float64
    a = PAPER.evolve(initial=gi)
    b = PAPER.evolve(initial=GivenInitial(pos.copy(), vel.copy()))
    assert a == b and hash(a) == hash(b)
    pos[0, 0] += 1e-6  # the scene holds a copy
    assert a.initial.positions[0, 0] != pos[0, 0]


# --------------------------------------------------------------------------- dict / TOML structure

valid_keys = {
    "": Scene._KEYS,
    "species[0]": ["type", "name", "diameter", "count", "mass", "density"],
    "restitution": ["type", "pair", "wall", "base"],
    "container": ["type", "radius"],
    "base": ["type", "amplitude", "frequency", "phase"],
    "initial": ["type", "seed", "speed", "fill_height", "placement"],
    "stabilisers": ["type", "wall_speed", "base_rest_speed"],
}


def _table(d, where):
    if where == "":
        return d
    if where == "species[0]":
        return d["species"][0]
    return d[where]


@SETTINGS
@given(where=st.sampled_from(sorted(valid_keys)),
       key=st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12))
def test_unknown_key(where, key):
    if key in valid_keys[where]:
        return
    d = copy.deepcopy(PAPER_DICT)
    _table(d, where)[key] = 1
    field = f"{where}.{key}" if where else key
    e = raises_on(d, field)
    assert "unknown key" in str(e)


@pytest.mark.parametrize("where,typo,good", [
    ("", "specis", "species"), ("", "gravty", "gravity"), ("species[0]", "diamter", "diameter"),
    ("restitution", "walls", "wall"), ("initial", "fill_heigth", "fill_height"),
    ("stabilisers", "wall_sped", "wall_speed"), ("base", "amplitud", "amplitude"),
])
def test_unknown_key_suggests_nearest(where, typo, good, tmp_path):
    d = copy.deepcopy(PAPER_DICT)
    t = _table(d, where)
    if good in t:
        t[typo] = t.pop(good)
    else:
        t[typo] = 1
    import tomli_w
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(d))
    with pytest.raises(ValidationError) as info:
        Scene.from_toml(path)
    assert typo in str(info.value)
    assert f"did you mean {good!r}" in str(info.value)


@pytest.mark.parametrize("where,typ,good", [("container", "Cilinder", "Cylinder"),
                                            ("base", "SawtoothDriv", "SawtoothDrive"),
                                            ("initial", "RandomInit", "RandomInitial")])
def test_unknown_type_tag(where, typ, good):
    d = copy.deepcopy(PAPER_DICT)
    d[where]["type"] = typ
    e = raises_on(d, f"{where}.type")
    assert f"did you mean {good!r}" in str(e)


def test_missing_type_tag_and_required_keys():
    d = copy.deepcopy(PAPER_DICT)
    del d["container"]["type"]
    raises_on(d, "container.type")
    for key in ("species", "restitution", "container"):
        d = copy.deepcopy(PAPER_DICT)
        del d[key]
        raises_on(d, key)


def test_bad_toml_text():
    with pytest.raises(ValidationError, match="valid TOML"):
        Scene.from_toml_str("species = [")


class NoDict(CollisionRule):
    pass


class NoDictBoundary(Boundary):
    pass


def test_unserialisable_rule_and_boundary(tmp_path):
    sc = PAPER.evolve(rule=NoDict())
    with pytest.raises(ValidationError, match=r"^rule = .*NoDict"):
        sc.to_toml(tmp_path / "x.toml")
    with pytest.raises(ValidationError, match=r"^boundaries\[1\]"):
        PAPER.evolve(boundaries=[GoodBoundary(1.0), NoDictBoundary()]).to_toml()

    class Local(CollisionRule):
        def to_dict(self):
            return {}

        @classmethod
        def from_dict(cls, d):
            return cls()
    with pytest.raises(ValidationError, match="importable"):
        PAPER.evolve(rule=Local()).digest()
    with pytest.raises(ValidationError, match="rule"):
        PAPER.evolve(rule=0.9)


class GoodBoundary(Boundary):
    def __init__(self, x):
        super().__init__("wall")
        self.x = x

    def to_dict(self):
        return {"x": self.x}

    @classmethod
    def from_dict(cls, d):
        return cls(**d)


def test_bad_extension_class_path():
    d = copy.deepcopy(PAPER_DICT)
    d["rule"] = {"class": "granular.nonexistent.Rule"}
    raises_on(d, "rule.class")
    d["rule"] = {"c": 1.0}
    raises_on(d, "rule")


def test_paper_scene_bad_arguments():
    with pytest.raises(ValidationError, match=r"^drive = 'sawtoth'.*did you mean 'sawtooth'"):
        paper_scene(drive="sawtoth")
    with pytest.raises(ValidationError, match=r"size_ratio"):
        paper_scene(size_ratio=-0.8)
    with pytest.raises(ValidationError, match=r"mass_ratio"):
        paper_scene(mass_ratio=float("nan"))
    with pytest.raises(ValidationError, match=r"Species.diameter"):
        paper_scene(d1=0.0)


# --------------------------------------------------------------------------- missing keys, format_version

GIVEN_DICT = small_box_scene().evolve(initial=GivenInitial(*small_box_scene().initial_state())).to_dict()
BOX_DICT = small_box_scene().to_dict()
SINE_DICT = paper_scene(drive="sinusoidal").to_dict()


@pytest.mark.parametrize("scene_dict,where,key", [
    (PAPER_DICT, "species[0]", "name"), (PAPER_DICT, "species[0]", "diameter"),
    (PAPER_DICT, "species[1]", "count"), (PAPER_DICT, "restitution", "pair"),
    (PAPER_DICT, "restitution", "wall"), (PAPER_DICT, "restitution", "base"),
    (PAPER_DICT, "container", "radius"), (BOX_DICT, "container", "lengths"),
    (PAPER_DICT, "base", "amplitude"), (SINE_DICT, "base", "frequency"),
    (GIVEN_DICT, "initial", "positions"), (GIVEN_DICT, "initial", "velocities"),
])
def test_missing_required_key(scene_dict, where, key):
    """A table without a required key: a ValidationError naming it (was TypeError from attrs)."""
    d = copy.deepcopy(scene_dict)
    table = d["species"][int(where[-2])] if where.startswith("species") else d[where]
    del table[key]
    import tomli_w
    for load in (Scene.from_dict, lambda d: Scene.from_toml_str(tomli_w.dumps(d))):
        with pytest.raises(ValidationError) as info:
            load(d)
        assert info.value.field == f"{where}.{key}"
        assert str(info.value).startswith(f"{where}.{key} = None is invalid: a required key: ")
        assert str(info.value).endswith("(missing)")


def test_missing_key_of_a_class_built_directly():
    with pytest.raises(ValidationError, match=r"^Species\.diameter = None is invalid: a required key: a number > 0"):
        Species.from_dict({"name": "a", "count": 1, "mass": 1.0})


@pytest.mark.parametrize("version", [1.0, True, "1", 2, 0, [1]])
def test_format_version_must_be_the_integer(version):
    e = raises_on(mutate(lambda d: d.__setitem__("format_version", version)), "format_version")
    assert "the integer 1" in str(e)


def test_format_version_float_in_toml():
    text = PAPER.to_toml_str().replace("format_version = 1\n", "format_version = 1.0\n")
    with pytest.raises(ValidationError, match=r"^format_version = 1\.0 is invalid: the integer 1"):
        Scene.from_toml_str(text)
    assert Scene.from_toml_str(PAPER.to_toml_str()) == PAPER


# --------------------------------------------------------------------------- rule and boundary tables

CR2 = {"class": "granular_ext._rules.ConstantRestitution",
       "pair": [[0.9, 0.9], [0.9, 0.9]], "wall": [0.7, 0.7], "base": [0.8, 0.8]}
VR2 = dict(CR2, **{"class": "granular_ext._rules.ViscoelasticRestitution"})
TC2 = {"class": "granular_ext._rules.TCModel", "contact_time": 1e-4, "inner": CR2}
EB2 = {"class": "granular_ext._rules.ElasticBelow", "speed": 1e-3, "inner": VR2}
PLANE = {"class": "granular_ext._boundaries.PlaneWall", "point": [0.0, 0.0, 0.05], "normal": [0.0, 0.0, -1.0],
         "kind": "wall"}
CYL = {"class": "granular_ext._boundaries.CylinderWall", "radius": 0.05}
SAW = {"class": "granular_ext._boundaries.SawtoothBase", "amplitude": 1e-3, "frequency": 50.0, "phase": 0.0}
SINE = {"class": "granular_ext._boundaries.SinusoidalBase", "amplitude": 1e-3, "frequency": 50.0,
        "phase": 0.0, "tolerance": 1e-10, "max_iterations": 64}


def _with(table, **changes):
    t = copy.deepcopy(table)
    for k, v in changes.items():
        if v is None:
            del t[k]
        else:
            t[k] = v
    return t


def _ext_scene(where, table):
    d = copy.deepcopy(PAPER_DICT)
    if where == "rule":
        d["rule"] = table
    else:
        d["boundaries"] = [PLANE, table]
    return d


@pytest.mark.parametrize("where,table,field,text", [
    # missing keys
    ("rule", _with(CR2, pair=None), "rule.pair", "a required key"),
    ("rule", _with(VR2, base=None), "rule.base", "a required key"),
    ("rule", _with(TC2, contact_time=None), "rule.contact_time", "a required key"),
    ("rule", _with(TC2, inner=_with(CR2, wall=None)), "rule.inner.wall", "a required key"),
    ("rule", _with(EB2, inner=None), "rule.inner", "a required key"),
    ("boundaries[1]", _with(CYL, radius=None), "boundaries[1].radius", "a required key"),
    ("boundaries[1]", _with(PLANE, normal=None), "boundaries[1].normal", "a required key"),
    ("boundaries[1]", _with(SAW, frequency=None), "boundaries[1].frequency", "a required key"),
    ("boundaries[1]", _with(SINE, amplitude=None), "boundaries[1].amplitude", "a required key"),
    # unknown keys, with the nearest valid one
    ("rule", _with(CR2, wal=1.0), "rule.wal", "did you mean 'wall'"),
    ("rule", _with(TC2, contact_tme=1.0), "rule.contact_tme", "did you mean 'contact_time'"),
    ("rule", _with(EB2, inner=_with(VR2, pairs=1.0)), "rule.inner.pairs", "did you mean 'pair'"),
    ("boundaries[1]", _with(PLANE, colour="red"), "boundaries[1].colour", "unknown key in PlaneWall"),
    ("boundaries[1]", _with(PLANE, knd="wall"), "boundaries[1].knd", "did you mean 'kind'"),
    ("boundaries[1]", _with(CYL, radious=1.0), "boundaries[1].radious", "did you mean 'radius'"),
    ("boundaries[1]", _with(SAW, phse=0.1), "boundaries[1].phse", "did you mean 'phase'"),
    ("boundaries[1]", _with(SINE, tolerence=1.0), "boundaries[1].tolerence", "did you mean 'tolerance'"),
    # bad values
    ("rule", _with(CR2, pair=[[2.0, 0.9], [0.9, 0.9]]), "rule.pair", "[0, 1]"),
    ("rule", _with(CR2, wall="x"), "rule.wall", "one per species"),
    ("rule", _with(CR2, pair=[[0.9], [0.9, 0.9]]), "rule.pair", "square"),
    ("rule", _with(VR2, wall=[-1.0, 0.5]), "rule.wall", ">= 0"),
    ("rule", _with(TC2, contact_time=-1.0), "rule.contact_time", ">= 0"),
    ("rule", _with(EB2, speed="fast"), "rule.speed", ">= 0"),
    ("rule", _with(TC2, inner=_with(CR2, base=[0.5, 1.5])), "rule.inner.base", "[0, 1]"),
    ("rule", _with(TC2, inner={"pair": 1}), "rule.inner", "'class'"),
    ("boundaries[1]", _with(CYL, radius=-1.0), "boundaries[1].radius", "> 0"),
    ("boundaries[1]", _with(CYL, radius=True), "boundaries[1].radius", "> 0"),
    ("boundaries[1]", _with(PLANE, point=[0.0, 0.0]), "boundaries[1].point", "3 finite"),
    ("boundaries[1]", _with(PLANE, normal=[0.0, 0.0, 0.0]), "boundaries[1].normal", "non-zero"),
    ("boundaries[1]", _with(PLANE, kind="lid"), "boundaries[1].kind", "'wall' or 'base'"),
    ("boundaries[1]", _with(SAW, amplitude=-1e-3), "boundaries[1].amplitude", ">= 0"),
    ("boundaries[1]", _with(SINE, frequency=0.0), "boundaries[1].frequency", "> 0"),
    ("boundaries[1]", _with(SINE, max_iterations=0.5), "boundaries[1].max_iterations", "integer"),
])
def test_rule_and_boundary_tables(where, table, field, text):
    """Every shipped rule and boundary: a missing, unknown or bad parameter is a
    ValidationError naming its path (was KeyError / ValueError, or ignored)."""
    e = raises_on(_ext_scene(where, table), field)
    assert e.field == field
    assert text in str(e)


def test_rule_and_boundary_tables_valid():
    for rule in (CR2, VR2, TC2, EB2):
        Scene.from_dict(_ext_scene("rule", rule))
    for b in (CYL, SAW, SINE):
        Scene.from_dict(_ext_scene("boundaries[1]", b))


def test_compiled_classes_built_directly_name_class_field():
    cr = ConstantRestitution([[0.9]], [0.7], [0.8])
    for make, field in [(lambda: ConstantRestitution([[2.0]], [0.5], [0.5]), "ConstantRestitution.pair"),
                        (lambda: ViscoelasticRestitution([[0.1]], [-1.0], [0.1]), "ViscoelasticRestitution.wall"),
                        (lambda: TCModel(3, 1e-4), "TCModel.inner"),
                        (lambda: ElasticBelow(cr, -1.0), "ElasticBelow.speed"),
                        (lambda: PlaneWall((0, 0), (0, 0, 1)), "PlaneWall.point"),
                        (lambda: PlaneWall((0, 0, 0), (0, 0, 1), kind="lid"), "PlaneWall.kind"),
                        (lambda: ConstantRestitution.from_dict({"pair": [[1.0]], "base": [1.0]}),
                         "ConstantRestitution.wall")]:
        with pytest.raises(ValidationError) as info:
            make()
        assert info.value.field == field
        assert isinstance(info.value, ValueError)  # (what these raised before)


class BareFromDict(CollisionRule):
    """A user rule whose from_dict does not validate its table."""

    def to_dict(self):
        return {"c": 1.0}

    @classmethod
    def from_dict(cls, d):
        float(d["c"])
        return cls()


def test_user_from_dict_errors_name_the_table():
    d = _ext_scene("rule", {"class": f"{__name__}.BareFromDict"})
    e = raises_on(d, "rule")
    assert "KeyError" in str(e) and "BareFromDict.from_dict()" in str(e)


# --------------------------------------------------------------------------- rule / boundaries objects

def _two_species(**kw):
    sp = [Species("a", 1e-3, 4, mass=1e-6), Species("b", 1e-3, 4, mass=1e-6)]
    return Scene(sp, Restitution.uniform(2), Cylinder(0.01), base=StaticBase(), **kw)


@pytest.mark.parametrize("value", [object(), 0.9, "ConstantRestitution", {"c": 1.0},
                                   PlaneWall((0, 0, 1), (0, 0, -1))])
def test_rule_must_be_a_collision_rule(value):
    """Was accepted, and failed only at Simulation() with AttributeError."""
    with pytest.raises(ValidationError) as info:
        _two_species(rule=value)
    assert info.value.field == "rule"
    assert "granular.CollisionRule instance" in str(info.value)
    assert "got an instance of " in str(info.value) and type(value).__qualname__ in str(info.value)


@pytest.mark.parametrize("value", [object(), None, 1.0, ConstantRestitution([[0.9]], [0.7], [0.8])])
def test_boundaries_must_be_boundaries(value):
    with pytest.raises(ValidationError) as info:
        _two_species(boundaries=[PlaneWall((0, 0, 1), (0, 0, -1)), value])
    assert info.value.field == "boundaries[1]"
    assert "granular.Boundary instance" in str(info.value) and "got an instance of" in str(info.value)


@pytest.mark.parametrize("rule,field", [
    (ConstantRestitution([[0.9]], [0.5], [0.5]), "rule.pair"),
    (ViscoelasticRestitution([[0.1]], [0.1], [0.1]), "rule.pair"),
    (TCModel(ConstantRestitution([[0.9]], [0.5], [0.5]), 1e-4), "rule.inner.pair"),
    (ElasticBelow(TCModel(ConstantRestitution([[0.9]], [0.5], [0.5]), 1e-4), 1e-3), "rule.inner.inner.pair"),
])
def test_rule_with_fewer_species_than_the_scene(rule, field):
    """Rejected by Scene (was accepted, then ValueError at Simulation())."""
    with pytest.raises(ValidationError) as info:
        _two_species(rule=rule)
    assert info.value.field == field
    assert "1 species, the scene has 2" in str(info.value)
    # enough species: fine (more are allowed, as Simulation allows them)
    _two_species(rule=ConstantRestitution([[0.9] * 3] * 3, [0.5] * 3, [0.5] * 3))
    _two_species(rule=NoDict())            # a rule without tables: any number of species


# --------------------------------------------------------------------------- derived quantities

@pytest.mark.parametrize("kw,field", [
    (dict(diameter=1e-3, density=1e-320), "density"),        # mass underflows to 0
    (dict(diameter=1e-110, density=1e3), "density"),         # volume, then mass underflow
    (dict(diameter=1e100, density=1e300), "density"),        # mass overflows
    (dict(diameter=5e-324, mass=1.0), "diameter"),           # radius d / 2 rounds to 0
    (dict(diameter=1e103, mass=1.0), "diameter"),            # pi d^3 / 6 overflows
])
def test_derived_mass_and_radius_finite_and_positive(kw, field):
    """Species(density=1e-320) had mass 0.0 and the run gave NaN silently."""
    with pytest.raises(ValidationError) as info:
        Species("a", count=1, **kw)
    assert info.value.field == f"Species.{field}"
    d = copy.deepcopy(PAPER_DICT)
    d["species"][0] = {"type": "Species", "name": "a", "count": 1, **kw}
    raises_on(d, f"species[0].{field}")


def test_tiny_but_representable_mass_is_fine():
    assert Species("a", 1e-3, 1, density=1e-300).mass > 0


# --------------------------------------------------------------------------- lattice placement

def test_lattice_that_does_not_fit_is_rejected_at_construction():
    """No FCC lattice site for every sphere: the error comes from Scene (it came
    from Simulation() / initial_state() before)."""
    kw = dict(species=[Species("a", 1e-2, 2, density=800.0), Species("b", 3.3e-3, 2, mass=3e-7)],
              restitution=Restitution.uniform(2), container=Cylinder(0.0123), base=StaticBase())
    with pytest.raises(ValidationError) as info:
        Scene(**kw, initial=RandomInitial(seed=3, fill_height=0.0099, placement="lattice"))
    assert info.value.field == "initial.placement"
    assert "no FCC lattice with spacing > 0.01 has 4 sites" in str(info.value)
    s = Scene(**kw, initial=RandomInitial(seed=3, fill_height=0.0099, placement="random"))
    assert s.initial_state()[0].shape == (4, 3)


# --------------------------------------------------------------------------- GivenInitial hash

def test_given_initial_hash_agrees_with_equality():
    """0.0 == -0.0, so the hashes agree (they differed: hash of the raw bytes)."""
    kw = dict(species=[Species("a", 1e-3, 1, mass=1e-6)], restitution=Restitution.uniform(1),
              container=Cylinder(0.01), base=StaticBase())
    a = Scene(**kw, initial=GivenInitial([[0.0, 0.0, 0.005]], [[0.0, -0.0, 0.0]]))
    b = Scene(**kw, initial=GivenInitial([[-0.0, 0.0, 0.005]], [[0.0, 0.0, -0.0]]))
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert hash(a.initial) == hash(b.initial)
    # digest() hashes the exact serialised values (documented): the signs of zero differ
    assert a.digest() != b.digest()
    assert Scene.from_toml_str(b.to_toml_str()).digest() == b.digest()
