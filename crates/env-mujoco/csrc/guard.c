/* Error guard for MuJoCo calls (see MUJOCO.md section 6).
 *
 * MuJoCo's error callback must not return. This shim installs a C handler that, while
 * a guarded call is running on this thread, copies the message and longjmps back to
 * that call's setjmp, so Rust sees an error code. No Rust frame ever lies between the
 * setjmp and the longjmp. Outside a guarded call the handler logs and aborts. */
#include <setjmp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <mujoco/mujoco.h>

typedef void (*tbs_log_fn)(int level, const char *msg);

static tbs_log_fn tbs_logger = NULL;
static __thread jmp_buf *tbs_jump = NULL;
static __thread char tbs_message[1024];

static void tbs_on_error(const char *msg) {
  if (tbs_jump != NULL) {
    snprintf(tbs_message, sizeof tbs_message, "%s", msg);
    longjmp(*tbs_jump, 1);
  }
  if (tbs_logger != NULL) tbs_logger(2, msg);
  fprintf(stderr, "MuJoCo error outside a guarded call (aborting): %s\n", msg);
  abort();
}

static void tbs_on_warning(const char *msg) {
  if (tbs_logger != NULL) tbs_logger(1, msg);
}

void tbs_install_handlers(tbs_log_fn logger) {
  tbs_logger = logger;
  mju_user_error = tbs_on_error;
  mju_user_warning = tbs_on_warning;
}

#define TBS_GUARD(call)                                            \
  jmp_buf buf;                                                     \
  jmp_buf *volatile previous = tbs_jump;                           \
  if (setjmp(buf) != 0) {                                          \
    tbs_jump = previous;                                           \
    snprintf(err, (size_t)err_size, "%s", tbs_message);            \
    return 0;                                                      \
  }                                                                \
  tbs_jump = &buf;                                                 \
  call;                                                            \
  tbs_jump = previous;                                             \
  return 1;

int tbs_make_data(const mjModel *m, mjData **out, char *err, int err_size) {
  TBS_GUARD(*out = mj_makeData(m))
}

int tbs_make_scene(const mjModel *m, mjvScene *scn, int maxgeom, char *err, int err_size) {
  TBS_GUARD(mjv_makeScene(m, scn, maxgeom))
}

int tbs_make_context(const mjModel *m, mjrContext *con, int fontscale, char *err,
                     int err_size) {
  TBS_GUARD(mjr_makeContext(m, con, fontscale))
}

int tbs_kinematics(const mjModel *m, mjData *d, char *err, int err_size) {
  TBS_GUARD(mj_kinematics(m, d); mj_camlight(m, d))
}

int tbs_render_camera(const mjModel *m, mjData *d, const mjvOption *opt,
                      const mjvPerturb *pert, mjvCamera *cam, mjvScene *scn,
                      const mjrContext *con, int update_scene, int width, int height,
                      unsigned char *rgb, float *depth, char *err, int err_size) {
  mjrRect viewport = {0, 0, width, height};
  TBS_GUARD(
      if (update_scene) mjv_updateScene(m, d, opt, pert, cam, mjCAT_ALL, scn);
      else mjv_updateCamera(m, d, cam, scn);
      mjr_render(viewport, scn, con);
      mjr_readPixels(rgb, depth, viewport, con))
}

int tbs_update_scene(const mjModel *m, mjData *d, const mjvOption *opt,
                     const mjvPerturb *pert, mjvCamera *cam, mjvScene *scn, char *err,
                     int err_size) {
  TBS_GUARD(mjv_updateScene(m, d, opt, pert, cam, mjCAT_ALL, scn))
}
