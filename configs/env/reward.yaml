# Reward weights of gafd/MultiFunctionFinger-v0 (paid on the final step only; see the env's
# docstring, "Rewards"). reward = epsilon * mean_i clip(eps_final_i / eps_best_i, 0, 1)
#                              + success * (MuJoCo pick success rate; 0 when simulate=False)
#                              + collision_free * (collision-free rate of the clash check)
#                              - infeasible_penalty   when no finger could be built
#                              - invalid_action_penalty  on a masked action (invalid_action="penalize", the default)
epsilon: 1.0
success: 1.0
collision_free: 0.5
infeasible_penalty: 1.0
invalid_action_penalty: 1.0
