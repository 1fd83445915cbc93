"""Light fields: single fields (:mod:`.base`), parametric light models and per-swarm batches of
fields (:mod:`.light`), and seeded field distributions with held-out test fields
(:mod:`.distributions`). Every public name is importable from ``kilo_env.fields``."""

from kilo_env.fields.base import (
    FIELD_NAMES,
    LIGHT_MAX,
    QUAD_ORDER,
    QUAD_PANELS,
    ROI_HALF_WIDTH_M,
    CallableField,
    Field,
    GaussianMixtureField,
    ImageField,
    MovingSourceField,
    RadialField,
    RampField,
    _check_light,
    _check_positive,
    _quadrature_grid,
    make_field,
)
from kilo_env.fields.distributions import (
    DISTRIBUTION_NAMES,
    FAMILY_TYPES,
    FIELD_DISTRIBUTIONS,
    ConeFamily,
    FieldDistribution,
    GaussianMixtureFamily,
    HeldOutField,
    RampFamily,
    RidgeFamily,
    distribution_from_dict,
    field_distribution,
    held_out_fields,
)
from kilo_env.fields.light import (
    COMPONENT_TYPES,
    Checker,
    Component,
    Cone,
    FieldBatch,
    Gaussian,
    LightModel,
    Ramp,
    Ridge,
    Ring,
    Stripes,
    as_light_model,
    component_from_dict,
    field_from_dict,
    field_to_dict,
)

__all__ = [
    "COMPONENT_TYPES", "DISTRIBUTION_NAMES", "FAMILY_TYPES", "FIELD_DISTRIBUTIONS",
    "FIELD_NAMES", "LIGHT_MAX", "QUAD_ORDER", "QUAD_PANELS", "ROI_HALF_WIDTH_M",
    "CallableField", "Checker", "Component", "Cone", "ConeFamily", "Field", "FieldBatch",
    "FieldDistribution", "Gaussian", "GaussianMixtureField", "GaussianMixtureFamily",
    "HeldOutField", "ImageField", "LightModel", "MovingSourceField", "RadialField", "Ramp",
    "RampFamily", "RampField", "Ridge", "RidgeFamily", "Ring", "Stripes", "_check_light",
    "_check_positive",
    "_quadrature_grid", "as_light_model", "component_from_dict", "distribution_from_dict",
    "field_distribution", "field_from_dict", "field_to_dict", "held_out_fields", "make_field",
]
