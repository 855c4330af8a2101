/* Live tuning from C: `tune INSTANCE NAME VALUE [NAME VALUE ...]` sets each parameter of a
 * running plant and prints the step it acts from, or why the plant refused it (exit 1).
 *
 *   cc -std=c11 tune.c -I clients/c/include -L target/release -lqrm_client_c -o tune
 */
#include <stdio.h>
#include <stdlib.h>

#include "qrm_client.h"

int main(int argc, char **argv) {
    if (argc < 4 || argc % 2 != 0) {
        fprintf(stderr, "usage: %s INSTANCE NAME VALUE [NAME VALUE ...]\n", argv[0]);
        return 2;
    }
    qrm_tuner *tuner = NULL;
    if (qrm_tuner_open(argv[1], 5.0, &tuner) != QRM_OK) {
        fprintf(stderr, "cannot open: %s\n", qrm_last_error());
        return 2;
    }
    int refused = 0;
    for (int i = 2; i + 1 < argc; i += 2) {
        qrm_param_response_v2 r;
        int rc = qrm_tuner_set(tuner, argv[i], strtod(argv[i + 1], NULL), 0, &r);
        if (rc == QRM_OK) {
            printf("%s = %g %s (was %g) from step %llu\n", r.name, r.value, r.unit, r.previous,
                   (unsigned long long)r.step);
        } else if (rc == QRM_ERR_REFUSED) {
            printf("refused %s: %s\n", argv[i], r.reason);
            refused = 1;
        } else {
            fprintf(stderr, "%s: %s\n", argv[i], qrm_last_error());
            qrm_tuner_close(tuner);
            return 2;
        }
    }
    qrm_tuner_close(tuner);
    return refused;
}
