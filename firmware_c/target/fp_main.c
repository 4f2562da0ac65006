/* Footprint image: the smallest program that makes one decision, so the linker map shows
 * what the policy costs in a real link (policy objects + the library helpers they pull in),
 * apart from this harness (startup, semihosting exit, this main). Run, it exits with
 * status = the call's status * 16 + action; host_sim/target.py only links and measures it.
 * Built twice: as is (what a firmware that only decides links) and with -DFP_ALL_RAW
 * (policy_decide_raw + policy_forward_raw + policy_sample_raw, the raw API in full); for the step
 * images of a short-memory model with -DFP_STEP (policy_memory_reset + one policy_step_raw) and
 * -DFP_STEP_SHIELDED (the same with policy_step_shielded_raw and a shield) or -DFP_STEP_ESCAPE
 * (policy_step_escape_raw with a shield and the stall escape: the argmax step + the stochastic head)
 * instead. */
#include <stdint.h>

#include "policy.h"

static volatile int16_t fp_obs[POLICY_N_INPUTS];
#if defined(FP_STEP_SHIELDED) || defined(FP_STEP_ESCAPE)
static volatile int16_t fp_shield[3]; /* step, radius, margin: unknown to the compiler, as fp_obs */
#endif
#if defined(FP_STEP_ESCAPE)
static volatile uint16_t fp_escape[2]; /* after, span */
#endif

int main(void)
{
    int16_t obs[POLICY_N_INPUTS];
    uint8_t action = 0u;
    for (uint32_t i = 0; i < POLICY_N_INPUTS; i++) {
        obs[i] = fp_obs[i];
    }
#if defined(FP_STEP) || defined(FP_STEP_SHIELDED) || defined(FP_STEP_ESCAPE)
    policy_memory_t mem;
    policy_memory_reset(&mem);
#if defined(FP_STEP_ESCAPE)
    const policy_shield_t shield = {fp_shield[0], fp_shield[1], fp_shield[2]};
    const policy_escape_t escape = {fp_escape[0], fp_escape[1]};
    policy_escape_state_t es;
    policy_escape_reset(&es, 1u);
    policy_status_t st = policy_step_escape_raw(&mem, &shield, &escape, &es, obs, &action);
#elif defined(FP_STEP_SHIELDED)
    const policy_shield_t shield = {fp_shield[0], fp_shield[1], fp_shield[2]};
    policy_status_t st = policy_step_shielded_raw(&mem, &shield, obs, &action);
#else
    policy_status_t st = policy_step_raw(&mem, obs, &action);
#endif
#else
    policy_status_t st = policy_decide_raw(obs, &action);
#endif
#if defined(FP_ALL_RAW)
    /* the whole raw API: forward (raw outputs) and the stochastic head too */
    policy_out_t out[POLICY_N_OUTPUTS];
    uint32_t rng = 1u, probs[POLICY_N_OUTPUTS];
    st |= policy_forward_raw(obs, &action, out);
    st |= policy_sample_raw(obs, &rng, &action, probs);
#endif
    return (int)st * 16 + (int)action;
}
