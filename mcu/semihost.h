/* ARM semihosting (bkpt 0xAB) for the bare-metal HAARN harness: host file I/O and exit, no libc.
 * QEMU: -semihosting-config enable=on,target=native. Not part of the model artifact. */
#ifndef HAARN_SEMIHOST_H
#define HAARN_SEMIHOST_H

#include <stdint.h>

#define SH_SYS_OPEN 0x01
#define SH_SYS_CLOSE 0x02
#define SH_SYS_WRITE0 0x04
#define SH_SYS_WRITE 0x05
#define SH_SYS_READ 0x06
#define SH_SYS_EXIT_EXTENDED 0x20
#define SH_ADP_STOPPED_APPLICATION_EXIT 0x20026

#define SH_MODE_RB 1
#define SH_MODE_WB 5

static inline int32_t sh_call(int32_t op, const void *arg)
{
    register int32_t r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static inline uint32_t sh_strlen(const char *s)
{
    uint32_t n = 0;
    while (s[n] != '\0') {
        n++;
    }
    return n;
}

static inline int32_t sh_open(const char *name, int32_t mode)
{
    uint32_t block[3];
    block[0] = (uint32_t)(uintptr_t)name;
    block[1] = (uint32_t)mode;
    block[2] = sh_strlen(name);
    return sh_call(SH_SYS_OPEN, block);
}

static inline int32_t sh_close(int32_t fd)
{
    uint32_t block[1];
    block[0] = (uint32_t)fd;
    return sh_call(SH_SYS_CLOSE, block);
}

/* Returns the number of bytes NOT transferred (0 on success), as the semihosting spec says. */
static inline int32_t sh_read(int32_t fd, void *buf, uint32_t len)
{
    uint32_t block[3];
    block[0] = (uint32_t)fd;
    block[1] = (uint32_t)(uintptr_t)buf;
    block[2] = len;
    return sh_call(SH_SYS_READ, block);
}

static inline int32_t sh_write(int32_t fd, const void *buf, uint32_t len)
{
    uint32_t block[3];
    block[0] = (uint32_t)fd;
    block[1] = (uint32_t)(uintptr_t)buf;
    block[2] = len;
    return sh_call(SH_SYS_WRITE, block);
}

static inline void sh_puts(const char *s)
{
    (void)sh_call(SH_SYS_WRITE0, s);
}

static inline void sh_exit(int32_t code)
{
    uint32_t block[2];
    block[0] = SH_ADP_STOPPED_APPLICATION_EXIT;
    block[1] = (uint32_t)code;
    (void)sh_call(SH_SYS_EXIT_EXTENDED, block);
    for (;;) {
    }
}

#endif /* HAARN_SEMIHOST_H */
