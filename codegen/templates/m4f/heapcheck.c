/* heapcheck.c -- the controller alone in an image (auvsym @AUVSYM_VERSION@):
 * linked with --gc-sections, whatever of the C library this image holds
 * the controller pulled in. auvsym lists its symbols: no malloc, free,
 * printf or _sbrk may be among them. */
#include <string.h>

#include "@PREFIX@_api.h"

volatile int heapcheck_status;

int main(void) {
    @PREFIX@_input in;
    @PREFIX@_output out;
    memset(&in, 0, sizeof in);
    memcpy(in.gains, @PREFIX@_scenario_gains, sizeof in.gains);
    heapcheck_status = @PREFIX@_eval(&in, &out);
#ifdef @GUARD@_N_ACTUATORS
    {
        @PREFIX@_allocation_input a;
        @PREFIX@_allocation_output b;
        memset(&a, 0, sizeof a);
        heapcheck_status += @PREFIX@_allocate(&a, &b);
    }
#endif
    return heapcheck_status;
}
