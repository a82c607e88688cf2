"""Walking-pattern planner: footsteps, ZMP preview control (Kajita et al.
2003), swing ankle trajectory and desired foot wrench.  Pure JAX."""
from bhr6p_jax.planning.footsteps import (
    Footsteps,
    make_footsteps,
    transfer_blend,
    zmp_reference_m,
)
from bhr6p_jax.planning.gait import (
    ANKLE_HEIGHT_M,
    FIRST_SWING_LEG,
    LEFT,
    RIGHT,
    GaitConfig,
    Timeline,
    timeline,
)
from bhr6p_jax.planning.plan import DEFAULT_MASS_KG, Plan, make_plan
from bhr6p_jax.planning.preview import (
    GRAVITY_M_S2,
    CartTable,
    PreviewGains,
    augmented_system,
    cart_table,
    cart_table_zmp_m,
    preview_control,
    preview_gains,
)
from bhr6p_jax.planning.swing import ankle_trajectory, lift_profile_m, swing_blend
from bhr6p_jax.planning.wrench import desired_wrench, support_split, total_vertical_force_n

__all__ = [
    "ANKLE_HEIGHT_M", "DEFAULT_MASS_KG", "FIRST_SWING_LEG", "GRAVITY_M_S2", "LEFT", "RIGHT",
    "CartTable", "Footsteps", "GaitConfig", "Plan", "PreviewGains", "Timeline",
    "ankle_trajectory", "augmented_system", "cart_table", "cart_table_zmp_m", "desired_wrench",
    "lift_profile_m", "make_footsteps", "make_plan", "preview_control", "preview_gains",
    "support_split", "swing_blend", "timeline", "total_vertical_force_n", "transfer_blend",
    "zmp_reference_m",
]
