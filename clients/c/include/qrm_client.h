/* qrm-hil C client, protocol version 2 (docs/protocol.md).
 * Link with -lqrm_client_c (target/release/libqrm_client_c.so). */
#ifndef QRM_CLIENT_H
#define QRM_CLIENT_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define QRM_PROTOCOL_VERSION 2u
/* Samples a client waits after its first command to be shown as the source's owner. */
#define QRM_OWNERSHIP_GRACE_SAMPLES 200u

/* Sample flags. */
#define QRM_CONTACT  (1u << 0)
#define QRM_SLIP     (1u << 1)
#define QRM_OVERRUN  (1u << 2)
#define QRM_FALLBACK (1u << 3)
#define QRM_LIMIT    (1u << 4)
#define QRM_ESTOP    (1u << 5)
#define QRM_LOCKSTEP (1u << 6)
#define QRM_FINAL    (1u << 7)
#define QRM_TUNED    (1u << 8) /* a live-tuning change acts from this sample's step */
#define QRM_ROAD_OWNER_RELAYED   (1u << 9)  /* the road owner is a relay (qrm link) for a client on another host */
#define QRM_DAMPER_OWNER_RELAYED (1u << 10) /* the damper owner is a relay */
/* Bits 16-23 / 24-31: the damper's / road's injected delay [steps] (lockstep --delay-steps:
 * a command answering sample k acts over step k + delay). */
#define QRM_DELAY_DAMPER(flags) (((flags) >> 16) & 0xffu)
#define QRM_DELAY_ROAD(flags)   (((flags) >> 24) & 0xffu)
/* Command flags. */
#define QRM_ESTOP_REQUEST (1u << 0)
#define QRM_TAKE_OVER     (1u << 1)

/* Status codes. */
enum qrm_status {
    QRM_OK = 0,
    QRM_ERR_ARGUMENT = 1,
    QRM_ERR_NO_PLANT = 2,
    QRM_ERR_TIMEOUT = 3,
    QRM_ERR_TRANSPORT = 4,
    QRM_ERR_VERSION = 5,
    /* Another client owns the source (or none does): this client's commands are not applied. */
    QRM_ERR_NOT_OWNER = 6,
    /* Another client took the source over (--take-over). */
    QRM_ERR_TAKEN_OVER = 7,
    /* The plant refused a tuning request: the response's reason says why; nothing changed. */
    QRM_ERR_REFUSED = 8
};

/* qrm::SensorSampleV2: the plant at the start of step `step`. SI units.
 * *_owner_lo/hi: the iceoryx2 UniquePublisherId of the publisher whose commands the plant applies
 * (0 and 0: none); *_owner_pid its process. */
typedef struct qrm_sensor_sample_v2 {
    uint32_t version, flags;
    uint64_t step, sim_time_ns, publish_time_ns, dt_ns;
    double z_m, beta_rad, phi_rad, z_dot_m_s, beta_dot_rad_s, phi_dot_rad_s, delta_m;
    double z_ddot_m_s2, fz_n, fx_n, u_m, u_dot_m_s, t_a_nm;
    uint64_t road_seq, damper_seq, overruns;
    uint64_t road_owner_lo, road_owner_hi, damper_owner_lo, damper_owner_hi;
    uint32_t road_owner_pid, damper_owner_pid;
} qrm_sensor_sample_v2;

_Static_assert(sizeof(qrm_sensor_sample_v2) == 208, "SensorSampleV2 size");
_Static_assert(offsetof(qrm_sensor_sample_v2, step) == 8, "step");
_Static_assert(offsetof(qrm_sensor_sample_v2, dt_ns) == 32, "dt_ns");
_Static_assert(offsetof(qrm_sensor_sample_v2, z_m) == 40, "z_m");
_Static_assert(offsetof(qrm_sensor_sample_v2, delta_m) == 88, "delta_m");
_Static_assert(offsetof(qrm_sensor_sample_v2, z_ddot_m_s2) == 96, "z_ddot_m_s2");
_Static_assert(offsetof(qrm_sensor_sample_v2, u_m) == 120, "u_m");
_Static_assert(offsetof(qrm_sensor_sample_v2, t_a_nm) == 136, "t_a_nm");
_Static_assert(offsetof(qrm_sensor_sample_v2, road_seq) == 144, "road_seq");
_Static_assert(offsetof(qrm_sensor_sample_v2, overruns) == 160, "overruns");
_Static_assert(offsetof(qrm_sensor_sample_v2, road_owner_lo) == 168, "road_owner_lo");
_Static_assert(offsetof(qrm_sensor_sample_v2, damper_owner_lo) == 184, "damper_owner_lo");
_Static_assert(offsetof(qrm_sensor_sample_v2, road_owner_pid) == 200, "road_owner_pid");
_Static_assert(offsetof(qrm_sensor_sample_v2, damper_owner_pid) == 204, "damper_owner_pid");

/* Live tuning (qrm/<instance>/params). Request flags: */
#define QRM_ALLOW_LOOSER (1u << 0) /* a safety limit may become looser while running */
/* Response status (0 accepted; otherwise refused, nothing changed). */
enum qrm_param_status {
    QRM_PARAM_OK = 0, QRM_PARAM_UNKNOWN_NAME = 1, QRM_PARAM_NOT_TUNABLE = 2, QRM_PARAM_NOT_FINITE = 3,
    QRM_PARAM_OUT_OF_RANGE = 4, QRM_PARAM_UNSTABLE = 5, QRM_PARAM_LOOSER_LIMIT = 6,
    QRM_PARAM_WRONG_VERSION = 7, QRM_PARAM_BAD_REQUEST = 8, QRM_PARAM_NO_SUCH_INDEX = 9,
    QRM_PARAM_RUN_ENDING = 10, QRM_PARAM_LOG_FULL = 11
};

/* qrm::ParamResponseV2: the plant's answer. value: the value now (after an accepted SET the
 * new one; `previous` the old); step: the first step a change acts over. Texts NUL-padded UTF-8. */
typedef struct qrm_param_response_v2 {
    uint32_t version, status;
    uint64_t request_id;
    double value, previous, min, max;
    uint64_t step;
    uint32_t changes, index, count, tighter_only;
    char name[32];
    char unit[16];
    char reason[256];
} qrm_param_response_v2;

_Static_assert(sizeof(qrm_param_response_v2) == 376, "ParamResponseV2 size");
_Static_assert(offsetof(qrm_param_response_v2, value) == 16, "value");
_Static_assert(offsetof(qrm_param_response_v2, step) == 48, "step");
_Static_assert(offsetof(qrm_param_response_v2, count) == 64, "count");
_Static_assert(offsetof(qrm_param_response_v2, name) == 72, "name");
_Static_assert(offsetof(qrm_param_response_v2, unit) == 104, "unit");
_Static_assert(offsetof(qrm_param_response_v2, reason) == 120, "reason");

typedef struct qrm_client qrm_client;
typedef struct qrm_tuner qrm_tuner;

/* wait_mode: 0 busy-poll, 1 tick event, 2 sleep until shortly before the next sample. */
int qrm_connect(const char *instance, int wait_mode, double timeout_s, qrm_client **out);
/* From now on commands carry QRM_TAKE_OVER until the samples show this client as the owner
 * (take_over 1), or not (0, the default). */
int qrm_set_take_over(qrm_client *client, int take_over);
/* A sample newer than the last one returned, or QRM_ERR_TIMEOUT; QRM_ERR_NOT_OWNER or
 * QRM_ERR_TAKEN_OVER when this client's commands are not applied (qrm_last_error names the owner). */
int qrm_wait_sample(qrm_client *client, double timeout_s, qrm_sensor_sample_v2 *out);
/* A torque [N m] answering `answers`; flags: QRM_ESTOP_REQUEST or 0. */
int qrm_send_damper(qrm_client *client, const qrm_sensor_sample_v2 *answers, double t_a_nm, uint32_t flags);
/* The plate [m] at sim time sim_time_ns, and its velocity [m/s], answering `answers`. */
int qrm_send_road(qrm_client *client, const qrm_sensor_sample_v2 *answers, uint64_t sim_time_ns, double u_m,
                  double u_dot_m_s);
void qrm_close(qrm_client *client);

/* Opens instance's params service, waiting up to timeout_s for its plant (and for each answer). */
int qrm_tuner_open(const char *instance, double timeout_s, qrm_tuner **out);
/* name = value from the plant's next step boundary; flags: QRM_ALLOW_LOOSER or 0. QRM_OK when
 * accepted (out->step: the step it acts from), QRM_ERR_REFUSED when refused (out->reason).
 * out may be NULL. */
int qrm_tuner_set(qrm_tuner *tuner, const char *name, double value, uint32_t flags,
                  qrm_param_response_v2 *out);
/* The current value of name with its unit and range. */
int qrm_tuner_get(qrm_tuner *tuner, const char *name, qrm_param_response_v2 *out);
void qrm_tuner_close(qrm_tuner *tuner);
/* The calling thread's last error message. */
const char *qrm_last_error(void);

#ifdef __cplusplus
}
#endif
#endif
