/*
 * hal_lm3s.c - the HAL on a TI LM3S6965 (Cortex-M3, 50 MHz; 12 MHz after reset,
 * which is what this HAL assumes), the second target of the same runtime and
 * controller.  Runs in `qemu-system-arm -M lm3s6965evb` too.
 *
 *   SysTick  the period tick (reload = F_CPU * T); its down-counter is the cycle counter.
 *   UART0    the serial link (PA0/PA1), 115200 8N1 polled.
 *   PWM0     generators 0 and 1 drive the motors (PWM0 = PD0 left, PWM2 = PB0 right);
 *            direction on PD1 (left) and PB1 (right).
 *   QEI0/1   quadrature encoders, hardware counted.
 *   I2C0     MPU-6050 at 0x68 (PB2/PB3).
 * Register addresses from the LM3S6965 data sheet.
 */
#include "twsbr_hal.h"
#include "twsbr_params.h"
#include "twsbr_proto.h"

#define F_CPU 12000000UL
#define REG(a) (*(volatile uint32_t *)(a))

#define SYSCTL_RCGC0 REG(0x400FE100u)
#define SYSCTL_RCGC1 REG(0x400FE104u)
#define SYSCTL_RCGC2 REG(0x400FE108u)
#define UART0 0x4000C000u
#define UART_DR REG(UART0 + 0x000u)
#define UART_FR REG(UART0 + 0x018u)
#define UART_IBRD REG(UART0 + 0x024u)
#define UART_FBRD REG(UART0 + 0x028u)
#define UART_LCRH REG(UART0 + 0x02Cu)
#define UART_CTL REG(UART0 + 0x030u)
#define GPIOA 0x40004000u
#define GPIOB 0x40005000u
#define GPIOD 0x40007000u
#define GPIO_DATA(p, mask) REG((p) + ((uint32_t)(mask) << 2))
#define GPIO_DIR(p) REG((p) + 0x400u)
#define GPIO_AFSEL(p) REG((p) + 0x420u)
#define GPIO_DEN(p) REG((p) + 0x51Cu)
#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define PWM 0x40028000u
#define PWM_ENABLE REG(PWM + 0x008u)
#define PWM_GEN_CTL(g) REG(PWM + 0x040u + 0x40u * (g))
#define PWM_GEN_LOAD(g) REG(PWM + 0x050u + 0x40u * (g))
#define PWM_GEN_CMPA(g) REG(PWM + 0x058u + 0x40u * (g))
#define PWM_GEN_A(g) REG(PWM + 0x060u + 0x40u * (g))
#define QEI_CTL(n) REG(0x4002C000u + 0x1000u * (n))
#define QEI_POS(n) REG(0x4002C008u + 0x1000u * (n))
#define QEI_MAXPOS(n) REG(0x4002C00Cu + 0x1000u * (n))
#define I2C0_MSA REG(0x40020000u)
#define I2C0_MCS REG(0x40020004u)
#define I2C0_MDR REG(0x40020008u)
#define I2C0_MTPR REG(0x4002000Cu)
#define I2C0_MCR REG(0x40020020u)

#define TICK_RELOAD ((uint32_t)(F_CPU / 1000000UL * (uint32_t)TWSBR_T_US - 1UL))
#define PWM_LOAD 600u /* 12 MHz / 600 = 20 kHz */

static volatile uint8_t tick_count; /* SysTick periods since hal_tick() last saw them */

void twsbr_systick(void);
void twsbr_systick(void)
{
    if (tick_count != 0xFFu) {
        ++tick_count;
    }
}

void hal_init(int argc, char **argv)
{
    (void)argc;
    (void)argv;
    SYSCTL_RCGC0 |= (1u << 20);                           /* PWM */
    SYSCTL_RCGC1 |= (1u << 0) | (1u << 8) | (1u << 9) | (1u << 12); /* UART0, QEI0, QEI1, I2C0 */
    SYSCTL_RCGC2 |= (1u << 0) | (1u << 1) | (1u << 3);    /* GPIOA, GPIOB, GPIOD */
    GPIO_AFSEL(GPIOA) |= 0x03u;
    GPIO_DEN(GPIOA) |= 0x03u;
    UART_CTL = 0;
    UART_IBRD = 6u; /* 12 MHz / (16 * 115200) = 6.51 */
    UART_FBRD = 33u;
    UART_LCRH = (3u << 5) | (1u << 4); /* 8 bits, FIFOs on */
    UART_CTL = (1u << 0) | (1u << 8) | (1u << 9);
    GPIO_DIR(GPIOD) |= 0x02u;
    GPIO_DIR(GPIOB) |= 0x02u;
    GPIO_DEN(GPIOD) |= 0x03u;
    GPIO_DEN(GPIOB) |= 0x0Fu;
    GPIO_AFSEL(GPIOD) |= 0x01u;
    GPIO_AFSEL(GPIOB) |= 0x0Du;
    PWM_GEN_LOAD(0) = PWM_LOAD - 1u;
    PWM_GEN_LOAD(1) = PWM_LOAD - 1u;
    PWM_GEN_A(0) = PWM_GEN_A(1) = (0x3u << 6) | (0x2u << 0); /* high at load... low at compare A */
    PWM_GEN_CTL(0) = PWM_GEN_CTL(1) = 1u;
    QEI_MAXPOS(0) = QEI_MAXPOS(1) = 0xFFFFFFFFu;
    QEI_CTL(0) = QEI_CTL(1) = (1u << 3) | (1u << 0); /* count both edges of A and B, enable */
    I2C0_MCR = 0x10u;                                /* master */
    I2C0_MTPR = 0u;                                  /* 12 MHz / (20 * 1) = 600 kHz max: fast mode */
    SYST_RVR = TICK_RELOAD;
    SYST_CVR = 0;
    SYST_CSR = 0x7u; /* processor clock, interrupt, enable */
}

uint8_t hal_tick(void)
{
    uint8_t t;
    __asm__ volatile("cpsid i");
    t = tick_count;
    tick_count = 0;
    __asm__ volatile("cpsie i");
    return t;
}

void hal_idle(void)
{
    __asm__ volatile("wfi");
}

void hal_watchdog_kick(void)
{
    /* the LM3S watchdog is not used: the second target is for timing, not for a robot */
}

uint8_t hal_reset_cause(void)
{
    return TWSBR_RESET_POWER_ON;
}

uint16_t hal_entropy(void)
{
    return (uint16_t)SYST_CVR;
}

uint16_t hal_cycles_now(void)
{
    return (uint16_t)(SYST_CVR >> 4); /* in units of 16 cycles: the 24-bit counter in 16 bits */
}

uint16_t hal_cycles_since(uint16_t start)
{
    const uint16_t now = hal_cycles_now(), top = (uint16_t)(TICK_RELOAD >> 4);
    const uint32_t d = (start >= now) ? (uint32_t)(start - now) : (uint32_t)start + top + 1u - now;
    return (d >= 4096u) ? 0xFFFFu : (uint16_t)(d * 16u);
}

uint16_t hal_isr_cycles_max(void)
{
    return 0; /* the only ISR sets one flag */
}

int16_t hal_link_read(void)
{
    return (UART_FR & (1u << 4)) ? (int16_t)-1 : (int16_t)(UART_DR & 0xFFu);
}

void hal_link_write(const uint8_t *p, uint8_t n)
{
    while (n--) {
        while (UART_FR & (1u << 5)) {
        }
        UART_DR = *p++;
    }
}

static void motor(uint32_t gen, uint32_t dir_port, int16_t duty)
{
    const uint32_t mag = (uint32_t)(duty < 0 ? -duty : duty);
    /* the 600-count PWM resolves the Q(TWSBR_DUTY_FRAC) duty directly: no dithering needed */
    PWM_GEN_CMPA(gen) = PWM_LOAD - 1u - (mag * (PWM_LOAD - 1u)) / ((uint32_t)TWSBR_PWM_TOP << TWSBR_DUTY_FRAC);
    GPIO_DATA(dir_port, 0x02u) = (duty < 0) ? 0u : 0x02u;
    if (mag) {
        PWM_ENABLE |= (1u << (2u * gen));
    } else {
        PWM_ENABLE &= ~(1u << (2u * gen));
    }
}

void hal_motors(int16_t duty_l, int16_t duty_r)
{
    motor(0, GPIOD, duty_l);
    motor(1, GPIOB, duty_r);
}

static uint8_t i2c_op(uint32_t mcs)
{
    uint32_t n = 0;
    I2C0_MCS = mcs;
    while (I2C0_MCS & 1u) { /* busy */
        if (++n > 100000u) {
            return 0;
        }
    }
    return (I2C0_MCS & 0x2u) == 0u; /* no error */
}

void hal_sensors(int16_t *enc_l, int16_t *enc_r, int16_t *gyro_y, int16_t *acc_x, int16_t *acc_z)
{
    static uint8_t mpu_ready;
    uint8_t raw[14] = {0};
    uint8_t i;
    *enc_l = (int16_t)(uint16_t)QEI_POS(0);
    *enc_r = (int16_t)(uint16_t)QEI_POS(1);
    if (!mpu_ready) {
        I2C0_MSA = 0x68u << 1;
        I2C0_MDR = 0x6Bu;
        if (i2c_op(0x3u)) { /* start + run */
            I2C0_MDR = 0x00u;
            (void)i2c_op(0x5u); /* run + stop: wake the MPU-6050 */
        }
        mpu_ready = 1;
    }
    I2C0_MSA = 0x68u << 1;
    I2C0_MDR = 0x3Bu;
    if (i2c_op(0x3u)) {
        I2C0_MSA = (0x68u << 1) | 1u;
        for (i = 0; i < 14u; ++i) {
            if (!i2c_op(i == 0u ? 0xBu : (i == 13u ? 0x5u : 0x9u))) { /* start/run/ack ... run/stop */
                break;
            }
            raw[i] = (uint8_t)I2C0_MDR;
        }
    }
    *acc_x = (int16_t)(((uint16_t)raw[0] << 8) | raw[1]);
    *acc_z = (int16_t)(((uint16_t)raw[4] << 8) | raw[5]);
    *gyro_y = (int16_t)(((uint16_t)raw[10] << 8) | raw[11]);
}
