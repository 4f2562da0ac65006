/* The stall escape of policy_step_escape_* (header-only, integer): argmax decisions, except for a
 * window of `span` decisions drawn from the softmax once `after` decisions in a row have executed
 * no "ahead" (the robot turns in place: a stall in front of a gap it does not take).
 *
 * Caller-held state, one per robot (reset at the start of an episode):
 *     rng    the xorshift32 state of the draws (nonzero; advanced only by a drawn decision)
 *     stall  executed non-ahead actions in a row (saturates at 65535)
 *     left   drawn decisions left in the current window
 * After each decision (drew: the window had a decision left, so this one was drawn):
 *     if drew: left -= 1
 *     stall = 0 if the executed action is ahead, else stall + 1
 *     if left == 0 and span > 0 and stall >= after: left = span, stall = 0
 * The executable specification is world/escape.py (tests/test_escape.py checks the C against it). */
#ifndef POLICY_ESCAPE_H
#define POLICY_ESCAPE_H

#include <stdint.h>

typedef struct policy_escape {
    uint16_t after; /* executed non-ahead actions in a row that open a window (18: half a turn at 10 deg) */
    uint16_t span;  /* drawn decisions per window (30; 0: never, the argmax step) */
} policy_escape_t;

#define POLICY_ESCAPE_DEFAULT {18u, 30u}

typedef struct policy_escape_state {
    uint32_t rng;
    uint16_t stall;
    uint16_t left;
} policy_escape_state_t;

/* Start of an episode: the draws' state (nonzero for the step to run), no stall, no window. */
static inline void policy_escape_reset(policy_escape_state_t *s, uint32_t rng_state)
{
    if (s) {
        s->rng = rng_state;
        s->stall = 0;
        s->left = 0;
    }
}

/* The state after a decision that executed `executed` (0 = ahead); drew: it was drawn (left > 0 before). */
static inline void policy_escape_next(const policy_escape_t *e, policy_escape_state_t *s, int drew, uint8_t executed)
{
    if (drew) {
        s->left = (uint16_t)(s->left - 1u);
    }
    s->stall = executed == 0 ? (uint16_t)0 : (uint16_t)(s->stall < 0xFFFFu ? s->stall + 1u : 0xFFFFu);
    if (s->left == 0 && e->span > 0 && s->stall >= e->after) {
        s->left = e->span;
        s->stall = 0;
    }
}

#endif /* POLICY_ESCAPE_H */
