/* startup_lm3s.c - vector table and reset handler for the LM3S6965: copy .data, zero .bss, run main. */
#include <stdint.h>

extern uint32_t _etext, _sdata, _edata, _sbss, _ebss, _estack;
int main(int argc, char **argv);
void twsbr_reset(void);
void twsbr_systick(void);
static void twsbr_fault(void);

/* word 0 is the initial stack pointer, words 1..15 the system exception handlers */
typedef struct {
    void *stack;
    void (*handler[15])(void);
} twsbr_vectors_t;

__attribute__((section(".vectors"), used)) static const twsbr_vectors_t vectors = {
    &_estack,
    {twsbr_reset, twsbr_fault, twsbr_fault, twsbr_fault, twsbr_fault, twsbr_fault, 0, 0, 0, 0, twsbr_fault, twsbr_fault, 0,
     twsbr_fault, twsbr_systick},
};

void twsbr_reset(void)
{
    uint32_t *src = &_etext, *dst = &_sdata;
    while (dst < &_edata) {
        *dst++ = *src++;
    }
    for (dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0;
    }
    (void)main(0, 0);
    for (;;) {
    }
}

static void twsbr_fault(void)
{
    for (;;) {
    }
}
