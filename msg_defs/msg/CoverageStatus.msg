# Diagnostics of one controller step, published on /coverage/status.

std_msgs/Header header            # stamp of the step (sim time under use_sim_time); frame_id = world frame
uint64 step                       # controller step counter
float64 cost                      # locational cost H of eq. (2) over the current density
string[] agents                   # agent namespaces, the order of every per-agent array below
float64[] mass                    # density mass of each agent's Voronoi cell
geometry_msgs/Point[] centroids   # density-weighted centroid of each cell (the CVT goal)
geometry_msgs/Point[] goals       # goal each agent was steered to (centroid, recruit point or frontier)
bool[] sensing                    # rho_i as last reported
int32[] assignment                # detected cluster each agent is allocated to; -1 = exploring
string qp_status                  # OSQP status name, or "fallback:<reason>"
float64 qp_solve_time_s           # wall time of the CBF-QP solve
uint32 qp_iterations
float64 min_pairwise_distance     # over the positions used in this step, metres
string[] stale_agents             # agents held as obstacles because their odometry is older than stale_timeout
string[] missing_agents           # agents never heard from, or dropped after dropout_timeout
float64 step_time_s               # wall time of this step in the node (core step, conversions, command publication)
float64 input_latency_s           # wall time from the latest pose receipt to the publication of this step's last command
uint32 qp_fallbacks               # steps so far whose CBF-QP was not solved (every agent was stopped), cumulative
uint32 dropped_messages           # pose and detection messages, and polygons within detections, refused so far, cumulative
uint32 bad_stamps                 # poses with a zero, future or backwards stamp so far, cumulative
# The inputs this step consumed, so that a recording can be re-run on exactly them (`coverage check`):
float64[] pose_times                        # per agent: the time (s, the controller's clock) the pose this step used
                                            # is taken at (its header stamp, or its receipt time); NaN = no pose yet
builtin_interfaces/Time[] detection_stamps  # per agent: header stamp of the detection folded in this step; zero = none
uint32[] detection_digests                  # per agent: CRC-32 of the CDR bytes of that detection (0 = none): which
                                            # one it was when several publishers sent one with its stamp; empty = not named
float64 actuation_delay_s                   # delay added to every pose's age in this step's safety margin (s)
# What the other nodes on the graph got wrong (docs/faults.md):
string[] inconsistent_agents      # a pose farther from the last than the agent could have moved (a second pose
                                  # source?) was refused: held still as a fixed obstacle until consistent again
string[] uncontrolled_agents      # not following their commands (a foreign cmd_vel, a stuck wheel): zero command,
                                  # an obstacle that may move at full speed; the others take the whole barrier
string hold                       # "" or why every agent was sent zero this step (e.g. a /clock not trusted)
float64 executor_lag_s            # how late the controller handled its inputs at the latest check (wall s); above
                                  # a control period it is falling behind
string overload                   # "" or what makes it fall behind: the busiest input since the previous check
