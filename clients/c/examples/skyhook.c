/* A skyhook damper controller in C on the qrm-hil C client.
 * cc -O2 skyhook.c -Iinclude -Ltarget/release -lqrm_client_c -lm -o skyhook
 * ./skyhook INSTANCE [CONNECT_TIMEOUT_S] */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "qrm_client.h"

#define C_SKY_N_S_M 2000.0
#define ARM_M 0.4
#define MAX_TORQUE_NM 400.0

int main(int argc, char **argv) {
    const char *instance = argc > 1 ? argv[1] : "default";
    double connect_s = argc > 2 ? atof(argv[2]) : 10.0;
    qrm_client *plant = NULL;
    if (qrm_connect(instance, 0, connect_s, &plant) != QRM_OK) {
        fprintf(stderr, "skyhook.c: %s\n", qrm_last_error());
        return 2;
    }
    unsigned long answered = 0;
    for (;;) {
        qrm_sensor_sample_v2 s;
        int rc = qrm_wait_sample(plant, 5.0, &s);
        if (rc != QRM_OK) {
            fprintf(stderr, "skyhook.c: %s\n", qrm_last_error());
            qrm_close(plant);
            return 1;
        }
        double t_a = C_SKY_N_S_M * s.z_dot_m_s * ARM_M * cos(s.beta_rad);
        t_a = fmax(-MAX_TORQUE_NM, fmin(MAX_TORQUE_NM, t_a));
        if (qrm_send_damper(plant, &s, t_a, 0) != QRM_OK) {
            fprintf(stderr, "skyhook.c: %s\n", qrm_last_error());
            qrm_close(plant);
            return 1;
        }
        answered++;
        if (s.flags & QRM_FINAL) break;
    }
    qrm_close(plant);
    printf("skyhook.c: answered %lu samples\n", answered);
    return 0;
}
