/* Bare-metal HAARN harness (QEMU mps2-an500 / mps2-an386, semihosting). Not part of the model artifact.
 *
 * haarn_in.bin    int32 N, int32 MODE, then N * HAARN_N_IN float32 inputs (little endian)
 * haarn_out.bin   MODE 0 only: per row HAARN_N_OUT float32 outputs of haarn_infer(), HAARN_N_OUT int8
 *                 output codes and HAARN_N_IN int8 input codes (haarn_quantize_input + haarn_infer_q)
 * haarn_stats.bin int32 rows, int32 deepest stack below the call site in bytes (painted-stack
 *                 measurement, max over rows), uint32 DWT CYCCNT delta summed over rows, uint32 DWT_CTRL
 *
 * MODE 1 calls only haarn_infer() once per row, so an instruction trace filtered to the model's code counts
 * exactly one inference per row. MODE 2 also reads the DWT cycle counter around each haarn_infer().
 */
#include <stdint.h>
#include "haarn_int8.h"
#include "semihost.h"

#define CHUNK 64
#define PAINT_WORDS 1024u
#define PAINT 0xC5A3E1B7u

#define DEMCR (*(volatile uint32_t *)0xE000EDFCu)
#define DWT_CTRL (*(volatile uint32_t *)0xE0001000u)
#define DWT_CYCCNT (*(volatile uint32_t *)0xE0001004u)

static float in_buf[CHUNK * HAARN_N_IN];
static uint8_t out_buf[CHUNK * (HAARN_N_OUT * 4 + HAARN_N_OUT + HAARN_N_IN)];

static int fail(const char *why)
{
    sh_puts("haarn harness: ");
    sh_puts(why);
    sh_puts("\n");
    return 1;
}

static uint32_t get_sp(void)
{
    uint32_t sp;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    return sp;
}

int main(void)
{
    int32_t header[2];
    int32_t n, mode, done = 0, fd_in, fd_out = -1, fd_stats;
    uint32_t stack_max = 0u, cycles = 0u, dwt_ctrl = 0u;
    uint32_t stats[4];

    fd_in = sh_open("haarn_in.bin", SH_MODE_RB);
    if (fd_in < 0) {
        return fail("cannot open haarn_in.bin");
    }
    if (sh_read(fd_in, header, sizeof header) != 0) {
        return fail("haarn_in.bin: short header");
    }
    n = header[0];
    mode = header[1];
    if (n <= 0 || mode < 0 || mode > 2) {
        return fail("haarn_in.bin: bad header (N <= 0 or MODE not 0/1/2)");
    }
    if (mode == 0) {
        fd_out = sh_open("haarn_out.bin", SH_MODE_WB);
        if (fd_out < 0) {
            return fail("cannot open haarn_out.bin");
        }
    }
    if (mode == 2) {
        DEMCR |= (1u << 24);   /* TRCENA */
        DWT_CYCCNT = 0u;
        DWT_CTRL |= 1u;        /* CYCCNTENA */
        dwt_ctrl = DWT_CTRL;
    }
    while (done < n) {
        const int32_t rows = (n - done) < CHUNK ? (n - done) : CHUNK;
        int32_t r;
        uint8_t *o = out_buf;
        if (sh_read(fd_in, in_buf, (uint32_t)rows * HAARN_N_IN * sizeof(float)) != 0) {
            return fail("haarn_in.bin: short read");
        }
        for (r = 0; r < rows; r++) {
            const float *x = in_buf + r * HAARN_N_IN;
            float y[HAARN_N_OUT];
            if (mode == 0) {
                int8_t xq[HAARN_N_IN];
                int8_t yq[HAARN_N_OUT];
                volatile uint32_t *p;
                const uint32_t sp = get_sp();
                uint32_t low;
                for (p = (volatile uint32_t *)(sp - 4u); p >= (volatile uint32_t *)(sp - 4u * PAINT_WORDS); p--) {
                    *p = PAINT;
                }
                haarn_infer(x, y);
                for (p = (volatile uint32_t *)(sp - 4u * PAINT_WORDS); *p == PAINT && p < (volatile uint32_t *)sp; p++) {
                }
                low = (uint32_t)(uintptr_t)p;
                if (sp - low > stack_max) {
                    stack_max = sp - low;
                }
                haarn_quantize_input(x, xq);
                haarn_infer_q(xq, yq);
                {
                    const uint8_t *s = (const uint8_t *)y;
                    int32_t k;
                    for (k = 0; k < HAARN_N_OUT * 4; k++) {
                        *o++ = s[k];
                    }
                    for (k = 0; k < HAARN_N_OUT; k++) {
                        *o++ = (uint8_t)yq[k];
                    }
                    for (k = 0; k < HAARN_N_IN; k++) {
                        *o++ = (uint8_t)xq[k];
                    }
                }
            } else if (mode == 1) {
                haarn_infer(x, y);
            } else {
                const uint32_t c0 = DWT_CYCCNT;
                haarn_infer(x, y);
                cycles += DWT_CYCCNT - c0;
            }
        }
        if (mode == 0 && sh_write(fd_out, out_buf, (uint32_t)(o - out_buf)) != 0) {
            return fail("haarn_out.bin: short write");
        }
        done += rows;
    }
    sh_close(fd_in);
    if (fd_out >= 0) {
        sh_close(fd_out);
    }
    fd_stats = sh_open("haarn_stats.bin", SH_MODE_WB);
    if (fd_stats < 0) {
        return fail("cannot open haarn_stats.bin");
    }
    stats[0] = (uint32_t)done;
    stats[1] = stack_max;
    stats[2] = cycles;
    stats[3] = dwt_ctrl;
    if (sh_write(fd_stats, stats, sizeof stats) != 0) {
        return fail("haarn_stats.bin: short write");
    }
    sh_close(fd_stats);
    return 0;
}
