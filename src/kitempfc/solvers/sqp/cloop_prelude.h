/* kitempfc: included (-include) before CasADi's generated code of the SQP functions when it is
 * compiled with the C loop under -Wall -Wextra -Werror. It silences the warnings the generated
 * code emits; the loop's source (kitempfc.solvers.sqp.cloop.loop_build), appended after the
 * generated code, begins with the matching pop, so the loop itself is checked with every warning. */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
