"""Every nested TensorDict key swarmcast reads or writes, with its shape and unit, in one place.

Shapes use ``S`` scenarios (the env batch), ``N`` padded drones, ``K`` neighbour slots (4),
``P`` horizon samples (16), ``M`` obstacles (2), ``T`` steps, ``C`` control-point numbers (54).
Rollouts and datasets put time after the scenario dimension: ``[S, T, N, ...]``.
Positions are metres in the world frame unless a key says otherwise; floats are float32 outside
the QP and float64 inside it.

Example:
    >>> from swarmcast.core import keys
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
AGENT_POS_OBSERVED: NestedKey = ("agents", "pos_observed")  # [S, N(obs), N, 3] m, i senses j (diag: pos_measured)
AGENT_REFERENCE: NestedKey = ("agents", "reference")  # [S, N, 3, 3] (rho_0, rho_1, rho_2): m, m/s, m/s^2
AGENT_PLAN: NestedKey = ("agents", "plan")  # [S, N, P, 3] m, current plan U_i^k (reference positions)
AGENT_NEXT_REFERENCE: NestedKey = ("agents", "next_reference")  # [S, N, 3, 3] pinned reference of step k+1
AGENT_PREV_PLAN: NestedKey = ("agents", "prev_plan")  # [S, N, P, 3] m, U_i^{k-1}
AGENT_CONTROL_POINTS: NestedKey = ("agents", "control_points")  # [S, N, C] m, Bezier control points w
AGENT_NEIGHBOURS: NestedKey = ("agents", "neighbours")  # [S, N, K] int64, ids of nearest, -1 padded
AGENT_QP_STATUS: NestedKey = ("agents", "qp_status")  # [S, N] int64, QPStatus (0 = solved)
AGENT_FAIL_STREAK: NestedKey = ("agents", "fail_streak")  # [S, N] int64, consecutive QP failures
AGENT_GOAL_OFFSET: NestedKey = ("agents", "goal_offset")  # [S, N, 3] m, own migration point - scenario goal
STEP_COUNT: NestedKey = ("step_count",)  # [S, 1] int64, steps taken

# --- communication (channel transforms) --------------------------------------------------------
MSG_RECEIVED: NestedKey = ("message", "received")  # [S, N, K, P, 3] m, latest plan received per slot
MSG_AGE: NestedKey = ("message", "age")  # [S, N, K] int64, steps since that message was sent
MSG_VALID: NestedKey = ("message", "valid")  # [S, N, K] bool, a message was ever received

# --- predictions (predictor plugins) -----------------------------------------------------------
PRED_MEAN: NestedKey = ("pred", "mean")  # [S, N, K, P, 3] m, predicted neighbour plans U~_j
PRED_STD: NestedKey = ("pred", "std")  # [S, N, K, P, 3] m, predictive std (probabilistic only)

# --- controller diagnostics --------------------------------------------------------------------
QP_ITERATIONS: NestedKey = ("qp", "iterations")  # [S, N] int64
QP_PRIMAL_RESIDUAL: NestedKey = ("qp", "primal_residual")  # [S, N] float64
QP_PLANNED_COST: NestedKey = ("qp", "planned_cost")  # [S, N] float64, QP objective + dropped constant
QP_PLANNED_TERMS: NestedKey = ("qp", "planned_terms")  # [S, N, 5] float64, the five Eq. (obj) terms at the solution

# --- dataset-only keys -------------------------------------------------------------------------
EPISODE_SUCCESS: NestedKey = ("episode", "success")  # [S] bool
EPISODE_COLLISIONS: NestedKey = ("episode", "collisions")  # [S] int64
EPISODE_QP_FAILURES: NestedKey = ("episode", "qp_failures")  # [S] int64


# --- per-sample predictor features (docs/predictors.md §1) --------------------------------------------
# A sample is (ego i, target j, step k); batch dims ``[*B]`` ([B] in training, [S, N, K] in closed
# loop). Frames: "target frame" = world axes, origin p_hat_j(k), positions / S_P, velocities / S_V.
FRAME_ORIGIN: NestedKey = ("frame", "origin")  # [*B, 3] m, p_hat_j(k) (world)
TARGET_POS_HIST: NestedKey = ("target", "pos_hist")  # [*B, H+1, 3] sensed j, k-H..k, target frame
TARGET_PLAN: NestedKey = ("target", "plan")  # [*B, P, 3] m, ground truth U_j^k (world; training/eval only)
SWARM_POS_HIST: NestedKey = ("swarm", "pos_hist")  # [*B, H+1, N-1, 3] other drones, target frame (swarm-level)
SWARM_MASK: NestedKey = ("swarm", "mask")  # [*B, N-1] bool
GRAPH_POS: NestedKey = ("graph", "pos")  # [*B, H, 5, 3] node positions per history step, target frame
GRAPH_VEL: NestedKey = ("graph", "vel")  # [*B, H, 5, 3] node velocities (own id-tracked history) / S_V
GRAPH_MASK: NestedKey = ("graph", "mask")  # [*B, H, 5] bool, node 0 = j
GRAPH_ADJ: NestedKey = ("graph", "adj")  # [*B, H, 5, 5] float {0,1}, symmetric comm adjacency
OBSTACLE_PARAMS: NestedKey = ("obstacles", "params")  # [*B, M, 6] centre (target frame, /S_P) + semi-axes (/S_P)
CONTEXT_GOAL: NestedKey = ("context", "goal")  # [*B, 3] (p_mig - p_hat_j(k)) / S_P
PREV_PRED_MEAN: NestedKey = ("prev_pred", "mean")  # [*B, P, 3] i's previous prediction of j, re-aligned, target frame
PREV_PRED_VALID: NestedKey = ("prev_pred", "valid")  # [*B] bool
MSG_Z: NestedKey = ("message", "z")  # [*B, L] latest latent received from j
MSG_ORIGIN: NestedKey = ("message", "origin")  # [*B, 3] m, p_hat_j when that message was sent (world)
SENDER_PLAN: NestedKey = ("sender", "plan")  # [*B, P, 3] (U_j^k - p_j(k)) / S_P, a message encoder's input
SAMPLE_INDEX: NestedKey = ("sample", "index")  # [*B, 4] int64 (scenario, step k, ego i, target j)

S_P = 2.0  # m, position scale of the target frame
S_V = 1.5  # m/s, velocity scale
