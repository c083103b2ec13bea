/*
 * m3b_marks: a QEMU TCG plugin that counts the guest instructions executed
 * between marker instructions, for the m3-budget firmware.
 *
 * Markers are reserved Thumb-2 hints, `F3AF 80xx`: a NOP on a real
 * Cortex-M3 and in QEMU, never emitted by a compiler.
 *   xx = 0xA0       BEGIN: start counting
 *   xx = 0xA1       END:   the instructions since BEGIN become the pending sample
 *   xx = 0xB0 + k   COMMIT: the pending sample goes to channel k (0..31)
 * A sample counts the instructions from BEGIN (inclusive) to END
 * (exclusive): an empty region (BEGIN directly followed by END) counts 1.
 * The firmware measures that and the script subtracts it.
 *
 * Every instruction is counted with an inline add (exact: no per-block
 * approximation); only markers call back into the plugin. At exit the plugin
 * writes one line per used channel to QEMU's log (-d plugin -D FILE):
 *   m3b ch=K n=N min=A max=B sum=S argmax=I
 * (argmax: index of the sample that gave the max), plus the total count.
 *
 * Option profile=MASK (hex channel bit mask, e.g. profile=0xc for channels
 * 2 and 3): also count, per translated block, the instructions executed in
 * the samples committed to those channels, printed as
 *   m3b-prof vaddr=ADDR insns=N execs=E   (ADDR in decimal)
 * (one line per block start; the script maps them to symbols).
 *
 * Written against the QEMU plugin API version 1 (QEMU 4.2 to 8.x, Debian
 * 12's QEMU 7.2): the few declarations used are below, so no QEMU headers
 * are needed. Build: cc -O2 -shared -fPIC -o libm3b_marks.so m3b_marks.c
 */
#include <inttypes.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- the subset of the QEMU plugin API (version 1) used here ---- */
typedef uint64_t qemu_plugin_id_t;
typedef struct qemu_info_t {
    const char *target_name;
    struct {
        int min;
        int cur;
    } version;
    bool system_emulation;
    union {
        struct {
            int smp_vcpus;
            int max_vcpus;
        } system;
    };
} qemu_info_t;
struct qemu_plugin_tb;
struct qemu_plugin_insn;
enum qemu_plugin_cb_flags {
    QEMU_PLUGIN_CB_NO_REGS,
    QEMU_PLUGIN_CB_R_REGS,
    QEMU_PLUGIN_CB_RW_REGS,
};
enum qemu_plugin_op {
    QEMU_PLUGIN_INLINE_ADD_U64,
};
typedef void (*qemu_plugin_udata_cb_t)(qemu_plugin_id_t id, void *userdata);
typedef void (*qemu_plugin_vcpu_udata_cb_t)(unsigned int vcpu_index, void *userdata);
typedef void (*qemu_plugin_vcpu_tb_trans_cb_t)(qemu_plugin_id_t id, struct qemu_plugin_tb *tb);
void qemu_plugin_register_vcpu_tb_trans_cb(qemu_plugin_id_t id, qemu_plugin_vcpu_tb_trans_cb_t cb);
void qemu_plugin_register_vcpu_insn_exec_cb(struct qemu_plugin_insn *insn,
                                            qemu_plugin_vcpu_udata_cb_t cb,
                                            enum qemu_plugin_cb_flags flags, void *userdata);
void qemu_plugin_register_vcpu_insn_exec_inline(struct qemu_plugin_insn *insn,
                                                enum qemu_plugin_op op, void *ptr, uint64_t imm);
void qemu_plugin_register_vcpu_tb_exec_cb(struct qemu_plugin_tb *tb,
                                          qemu_plugin_vcpu_udata_cb_t cb,
                                          enum qemu_plugin_cb_flags flags, void *userdata);
uint64_t qemu_plugin_tb_vaddr(const struct qemu_plugin_tb *tb);
size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb *tb);
struct qemu_plugin_insn *qemu_plugin_tb_get_insn(const struct qemu_plugin_tb *tb, size_t idx);
const void *qemu_plugin_insn_data(const struct qemu_plugin_insn *insn);
size_t qemu_plugin_insn_size(const struct qemu_plugin_insn *insn);
void qemu_plugin_register_atexit_cb(qemu_plugin_id_t id, qemu_plugin_udata_cb_t cb, void *userdata);
void qemu_plugin_outs(const char *string);
/* ----------------------------------------------------------------- */

__attribute__((visibility("default"))) int qemu_plugin_version = 1;

#define CHANNELS 32

struct channel {
    uint64_t n, min, max, sum, argmax;
};

/* One vCPU (the M3): no atomics needed. */
static uint64_t insn_count;
static uint64_t begin_at;
static bool open_region;
static uint64_t pending;
static bool have_pending;
static uint64_t bad_marks;
static struct channel channels[CHANNELS];

/* Profiling (profile=MASK). */
struct block {
    uint64_t vaddr;
    uint64_t n_insns;
    uint64_t insns; /* in committed samples of the profiled channels */
    struct block *next;
};
static uint32_t profile_mask;
static struct block *blocks;
/* The blocks run in the present sample, in order. */
#define SCRATCH 262144
static struct block **scratch;
static size_t scratch_len;
static bool scratch_overflow;
static uint64_t profile_dropped;

static void on_block(unsigned int vcpu, void *udata)
{
    (void)vcpu;
    if (!open_region) {
        return;
    }
    if (scratch_len < SCRATCH) {
        scratch[scratch_len++] = udata;
    } else {
        scratch_overflow = true;
    }
}

static void on_mark(unsigned int vcpu, void *udata)
{
    (void)vcpu;
    unsigned op = (unsigned)(uintptr_t)udata;
    if (op == 0xA0) {
        begin_at = insn_count;
        open_region = true;
        scratch_len = 0;
        scratch_overflow = false;
    } else if (op == 0xA1) {
        if (!open_region) {
            bad_marks++;
            return;
        }
        pending = insn_count - begin_at;
        have_pending = true;
        open_region = false;
    } else if (op >= 0xB0 && op < 0xB0 + CHANNELS) {
        if (!have_pending) {
            bad_marks++;
            return;
        }
        struct channel *c = &channels[op - 0xB0];
        if (c->n == 0 || pending < c->min) {
            c->min = pending;
        }
        if (c->n == 0 || pending > c->max) {
            c->max = pending;
            c->argmax = c->n;
        }
        c->sum += pending;
        c->n++;
        have_pending = false;
        if (profile_mask & (1u << (op - 0xB0))) {
            if (scratch_overflow) {
                profile_dropped++;
            } else {
                for (size_t i = 0; i < scratch_len; i++) {
                    scratch[i]->insns += scratch[i]->n_insns;
                }
            }
        }
    }
}

/* The marker's hint byte, or -1. A Thumb-2 instruction is stored as two
   little-endian halfwords: F3AF 80xx is AF F3 xx 80 in memory. QEMU 7.2
   sometimes reports more bytes than the instruction has (the translator's
   look-ahead at the next halfword near a page end is appended), so only the
   first four are looked at; a 16-bit instruction cannot start with F3AF. */
static int marker_op(const struct qemu_plugin_insn *insn)
{
    if (qemu_plugin_insn_size(insn) < 4) {
        return -1;
    }
    const uint8_t *d = qemu_plugin_insn_data(insn);
    if (d[0] == 0xAF && d[1] == 0xF3 && d[3] == 0x80 && d[2] >= 0xA0 && d[2] < 0xB0 + CHANNELS) {
        return d[2];
    }
    return -1;
}

static void on_translate(qemu_plugin_id_t id, struct qemu_plugin_tb *tb)
{
    (void)id;
    size_t n = qemu_plugin_tb_n_insns(tb);
    if (profile_mask) {
        struct block *b = calloc(1, sizeof *b);
        if (b) {
            b->vaddr = qemu_plugin_tb_vaddr(tb);
            b->n_insns = n;
            b->next = blocks;
            blocks = b;
            qemu_plugin_register_vcpu_tb_exec_cb(tb, on_block, QEMU_PLUGIN_CB_NO_REGS, b);
        }
    }
    for (size_t i = 0; i < n; i++) {
        struct qemu_plugin_insn *insn = qemu_plugin_tb_get_insn(tb, i);
        int op = marker_op(insn);
        if (op >= 0) {
            qemu_plugin_register_vcpu_insn_exec_cb(insn, on_mark, QEMU_PLUGIN_CB_NO_REGS,
                                                   (void *)(uintptr_t)op);
        }
        qemu_plugin_register_vcpu_insn_exec_inline(insn, QEMU_PLUGIN_INLINE_ADD_U64,
                                                   &insn_count, 1);
    }
}

static void at_exit(qemu_plugin_id_t id, void *udata)
{
    (void)id;
    (void)udata;
    char line[256];
    for (int k = 0; k < CHANNELS; k++) {
        const struct channel *c = &channels[k];
        if (c->n == 0) {
            continue;
        }
        snprintf(line, sizeof line,
                 "m3b ch=%d n=%" PRIu64 " min=%" PRIu64 " max=%" PRIu64 " sum=%" PRIu64
                 " argmax=%" PRIu64 "\n",
                 k, c->n, c->min, c->max, c->sum, c->argmax);
        qemu_plugin_outs(line);
    }
    for (const struct block *b = blocks; b; b = b->next) {
        if (b->insns) {
            snprintf(line, sizeof line,
                     "m3b-prof vaddr=%" PRIu64 " insns=%" PRIu64 " execs=%" PRIu64 "\n",
                     b->vaddr, b->insns, b->insns / b->n_insns);
            qemu_plugin_outs(line);
        }
    }
    snprintf(line, sizeof line,
             "m3b total=%" PRIu64 " bad_marks=%" PRIu64 " profile_dropped=%" PRIu64 "\n",
             insn_count, bad_marks, profile_dropped);
    qemu_plugin_outs(line);
}

__attribute__((visibility("default"))) int qemu_plugin_install(qemu_plugin_id_t id,
                                                               const qemu_info_t *info,
                                                               int argc, char **argv)
{
    for (int i = 0; i < argc; i++) {
        if (strncmp(argv[i], "profile=", 8) == 0) {
            profile_mask = (uint32_t)strtoul(argv[i] + 8, NULL, 16);
        } else {
            fprintf(stderr, "m3b_marks: unknown option %s\n", argv[i]);
            return -1;
        }
    }
    if (profile_mask) {
        scratch = calloc(SCRATCH, sizeof *scratch);
        if (!scratch) {
            return -1;
        }
    }
    if (info->version.min > 1) {
        fprintf(stderr, "m3b_marks: written for plugin API 1, this QEMU needs >= %d\n",
                info->version.min);
        return -1;
    }
    memset(channels, 0, sizeof channels);
    qemu_plugin_register_vcpu_tb_trans_cb(id, on_translate);
    qemu_plugin_register_atexit_cb(id, at_exit, NULL);
    return 0;
}
