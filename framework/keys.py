"""Every nested TensorDict key swarmcast reads or writes, with its shape and unit, in one place.

Shapes use ``S`` scenarios (the env batch), ``N`` padded drones, ``K`` neighbour slots (4),
``P`` horizon samples (16), ``M`` obstacles (2), ``T`` steps, ``C`` control-point numbers (54).
Rollouts and datasets put time after the scenario dimension: ``[S, T, N, ...]``.
Positions are metres in the world frame unless a key says otherwise; floats are float32 outside
the QP and float64 inside it.

Example:
    >>> from swarmcast import keys
    >>> keys.AGENT_POS
    ('agents', 'pos')
"""

from __future__ import annotations

NestedKey = tuple[str, ...]

# --- scenario (static per episode) -------------------------------------------------------------
SCENARIO_SEED: NestedKey = ("scenario", "seed")  # [S] int64, the scenario's master seed
SCENARIO_N_AGENTS: NestedKey = ("scenario", "n_agents")  # [S] int64, real drones (<= N)
SCENARIO_GOAL: NestedKey = ("scenario", "goal")  # [S, 3] m, migration point p_mig
OBSTACLE_CENTER: NestedKey = ("scenario", "obstacle_center")  # [S, M, 3] m, ellipsoid centres C_m
OBSTACLE_AXES: NestedKey = ("scenario", "obstacle_axes")  # [S, M, 3] m, semi-axes r_m
OBSTACLE_GAP: NestedKey = ("scenario", "obstacle_gap")  # [S] m, ellipsoid-ellipsoid distance

# --- per-drone state (env observation) ---------------------------------------------------------
AGENT_MASK: NestedKey = ("agents", "mask")  # [S, N] bool, True for real drones
AGENT_POS: NestedKey = ("agents", "pos")  # [S, N, 3] m, true position p_i(k)
AGENT_VEL: NestedKey = ("agents", "vel")  # [S, N, 3] m/s, true velocity v_i(k)
AGENT_POS_MEASURED: NestedKey = ("agents", "pos_measured")  # [S, N, 3] m, sensed p_hat_i(k)
AGENT_REFERENCE: NestedKey = ("agents", "reference")  # [S, N, 3, 3] (rho_0, rho_1, rho_2): m, m/s, m/s^2
AGENT_PLAN: NestedKey = ("agents", "plan")  # [S, N, P, 3] m, current plan U_i^k (reference positions)
AGENT_PREV_PLAN: NestedKey = ("agents", "prev_plan")  # [S, N, P, 3] m, U_i^{k-1}
AGENT_CONTROL_POINTS: NestedKey = ("agents", "control_points")  # [S, N, C] m, Bezier control points w
AGENT_NEIGHBOURS: NestedKey = ("agents", "neighbours")  # [S, N, K] int64, ids of nearest, -1 padded
AGENT_QP_STATUS: NestedKey = ("agents", "qp_status")  # [S, N] int64, QPStatus (0 = solved)
AGENT_FAIL_STREAK: NestedKey = ("agents", "fail_streak")  # [S, N] int64, consecutive QP failures
AGENT_REF_ACCEL: NestedKey = ("agents", "ref_accel")  # [S, N, 3] m/s^2, executed reference accel f''(0)
STEP_COUNT: NestedKey = ("step_count",)  # [S, 1] int64, steps taken

# --- communication (channel transforms) --------------------------------------------------------
MSG_PLAN: NestedKey = ("message", "plan")  # [S, N, P, 3] m, plan each drone broadcast last step
MSG_RECEIVED: NestedKey = ("message", "received")  # [S, N, K, P, 3] m, latest plan received per slot
MSG_AGE: NestedKey = ("message", "age")  # [S, N, K] int64, steps since that message was sent
MSG_VALID: NestedKey = ("message", "valid")  # [S, N, K] bool, a message was ever received

# --- predictions (predictor plugins) -----------------------------------------------------------
PRED_MEAN: NestedKey = ("pred", "mean")  # [S, N, K, P, 3] m, predicted neighbour plans U~_j
PRED_STD: NestedKey = ("pred", "std")  # [S, N, K, P, 3] m, predictive std (probabilistic only)

# --- controller diagnostics --------------------------------------------------------------------
QP_ITERATIONS: NestedKey = ("qp", "iterations")  # [S, N] int64
QP_PRIMAL_RESIDUAL: NestedKey = ("qp", "primal_residual")  # [S, N] float64
QP_Q: NestedKey = ("qp", "q")  # [S, N, 184] linear cost of the solved QP (centred frame)
QP_SOLUTION: NestedKey = ("qp", "z")  # [S, N, 184] primal solution (centred frame)

# --- per-step costs (incurred, world frame, see swarmcast.metrics) -------------------------------
COST_MIGRATION: NestedKey = ("cost", "migration")  # [S, N]
COST_EFFORT: NestedKey = ("cost", "effort")  # [S, N]
COST_SAFE_AGENT: NestedKey = ("cost", "safe_agent")  # [S, N]
COST_SAFE_OBSTACLE: NestedKey = ("cost", "safe_obstacle")  # [S, N]
COST_COHESION: NestedKey = ("cost", "cohesion")  # [S, N]

# --- dataset-only keys -------------------------------------------------------------------------
EPISODE_SUCCESS: NestedKey = ("episode", "success")  # [S] bool
EPISODE_COLLISIONS: NestedKey = ("episode", "collisions")  # [S] int64
EPISODE_QP_FAILURES: NestedKey = ("episode", "qp_failures")  # [S] int64

ACTION: NestedKey = ("action",)  # [S, N, P, 3] m, the plans chosen this step (policy output)
DONE: NestedKey = ("done",)
TERMINATED: NestedKey = ("terminated",)
