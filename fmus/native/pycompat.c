/* What the native FMUs borrow from CPython, bit for bit: see pycompat.h. */
#include "pycompat.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define PY_PI 3.141592653589793 /* math.pi */

/* --- exceptions --------------------------------------------------------------------------- */

const char *py_error_type(int err)
{
    static const char *const types[] = {"", "OverflowError", "ValueError", "ZeroDivisionError",
                                        "OverflowError", "ValueError", "OverflowError"};
    return err >= 0 && err <= PY_TOO_MANY ? types[err] : "Error";
}

const char *py_error_text(int err)
{
    static const char *const texts[] = {"", "math range error", "math domain error", "float division by zero",
                                        "cannot convert float infinity to integer",
                                        "cannot convert float NaN to integer", "more substeps than a C int holds"};
    return err >= 0 && err <= PY_TOO_MANY ? texts[err] : "unknown error";
}

/* --- float() of a str --------------------------------------------------------------------- */

/* str.isspace() on ASCII: what str.strip() and float() strip. */
int py_isspace(char c)
{
    return c == ' ' || (c >= '\t' && c <= '\r') || (c >= 0x1c && c <= 0x1f);
}

/* Copy the digits of a Python digitpart (digit (["_"] digit)*) from text[*i] to out[*o]. */
static int digit_part(const char *text, size_t n, size_t *i, char *out, size_t *o)
{
    size_t start = *i;
    while (*i < n) {
        char c = text[*i];
        if (c >= '0' && c <= '9') {
            out[(*o)++] = c;
            (*i)++;
        } else if (c == '_' && *i > start && *i + 1 < n && text[*i + 1] >= '0' && text[*i + 1] <= '9') {
            (*i)++;
        } else {
            break;
        }
    }
    return *i > start;
}

/* float(text[0:n]) as Python parses a str: surrounding whitespace, a sign, inf/infinity/nan,
 * decimal digits with single underscores between them, an exponent; no hex. 0 if invalid. */
int py_float(const char *text, size_t n, double *value)
{
    while (n && py_isspace(*text)) {
        text++;
        n--;
    }
    while (n && py_isspace(text[n - 1]))
        n--;
    if (n == 0 || n > 400)
        return 0;
    char clean[512];
    size_t i = 0, o = 0;
    if (text[0] == '+' || text[0] == '-')
        clean[o++] = text[i++];
    const char *rest = text + i;
    size_t left = n - i;
    static const char *const words[] = {"inf", "infinity", "nan"};
    for (int w = 0; w < 3; w++) {
        size_t len = strlen(words[w]);
        if (left == len) {
            size_t k = 0;
            while (k < len && (rest[k] | 0x20) == words[w][k])
                k++;
            if (k == len) {
                *value = w == 2 ? NAN : (text[0] == '-' ? -INFINITY : INFINITY);
                return 1;
            }
        }
    }
    int mantissa = digit_part(text, n, &i, clean, &o);
    if (i < n && text[i] == '.') {
        clean[o++] = text[i++];
        mantissa |= digit_part(text, n, &i, clean, &o);
    }
    if (!mantissa)
        return 0;
    if (i < n && (text[i] == 'e' || text[i] == 'E')) {
        clean[o++] = text[i++];
        if (i < n && (text[i] == '+' || text[i] == '-'))
            clean[o++] = text[i++];
        if (!digit_part(text, n, &i, clean, &o))
            return 0;
    }
    if (i != n)
        return 0;
    clean[o] = '\0';
    *value = strtod(clean, NULL);
    return 1;
}

/* --- Python's repr ----------------------------------------------------------------------- */

void py_repr_float(double value, char *out, size_t size)
{
    if (isnan(value)) {
        snprintf(out, size, "nan");
        return;
    }
    if (isinf(value)) {
        snprintf(out, size, value > 0 ? "inf" : "-inf");
        return;
    }
    if (value == 0.0) {
        snprintf(out, size, signbit(value) ? "-0.0" : "0.0");
        return;
    }
    char buffer[64];
    for (int precision = 1; precision <= 17; precision++) {
        snprintf(buffer, sizeof buffer, "%.*e", precision - 1, value);
        if (strtod(buffer, NULL) == value)
            break;
    }
    /* buffer: [-]d[.ddd]e[+-]xx -> the digits and the decimal point position */
    char digits[32];
    int n = 0, negative = buffer[0] == '-';
    const char *p = buffer + negative;
    for (; *p && *p != 'e'; p++)
        if (*p != '.')
            digits[n++] = *p;
    while (n > 1 && digits[n - 1] == '0')
        n--;
    digits[n] = '\0';
    int exponent = atoi(p + 1), decpt = exponent + 1;
    char text[64];
    size_t k = 0;
    if (negative)
        text[k++] = '-';
    if (decpt <= -4 || decpt > 16) {
        text[k++] = digits[0];
        if (n > 1) {
            text[k++] = '.';
            memcpy(text + k, digits + 1, (size_t)n - 1);
            k += (size_t)n - 1;
        }
        snprintf(text + k, sizeof text - k, "e%c%02d", exponent < 0 ? '-' : '+', abs(exponent));
    } else if (decpt <= 0) {
        text[k++] = '0';
        text[k++] = '.';
        for (int z = 0; z < -decpt; z++)
            text[k++] = '0';
        memcpy(text + k, digits, (size_t)n + 1);
    } else if (decpt >= n) {
        memcpy(text + k, digits, (size_t)n);
        k += (size_t)n;
        for (int z = 0; z < decpt - n; z++)
            text[k++] = '0';
        memcpy(text + k, ".0", 3);
    } else {
        memcpy(text + k, digits, (size_t)decpt);
        k += (size_t)decpt;
        text[k++] = '.';
        memcpy(text + k, digits + decpt, (size_t)(n - decpt) + 1);
    }
    snprintf(out, size, "%s", text);
}

void py_repr_str(const char *text, char *out, size_t size)
{
    char quote = strchr(text, '\'') && !strchr(text, '"') ? '"' : '\'';
    size_t k = 0;
    if (size < 8) {
        if (size)
            out[0] = '\0';
        return;
    }
    out[k++] = quote;
    for (const unsigned char *c = (const unsigned char *)text; *c && k + 6 < size; c++) {
        if (*c == '\\' || *c == (unsigned char)quote) {
            out[k++] = '\\';
            out[k++] = (char)*c;
        } else if (*c == '\n' || *c == '\r' || *c == '\t') {
            out[k++] = '\\';
            out[k++] = *c == '\n' ? 'n' : *c == '\r' ? 'r' : 't';
        } else if (*c < 0x20 || *c == 0x7f) {
            k += (size_t)snprintf(out + k, size - k, "\\x%02x", *c);
        } else {
            out[k++] = (char)*c;
        }
    }
    out[k++] = quote;
    out[k] = '\0';
}

/* --- random.Random: MT19937 as CPython's _random seeds and draws it ------------------------ */

#define MT_N 624
#define MT_M 397

static void init_genrand(py_random *r, uint32_t s)
{
    r->mt[0] = s;
    for (int i = 1; i < MT_N; i++)
        r->mt[i] = 1812433253u * (r->mt[i - 1] ^ (r->mt[i - 1] >> 30)) + (uint32_t)i;
    r->index = MT_N;
}

void py_random_seed(py_random *r, long long seed)
{
    /* random.Random(n) for an int n: init_by_array on the 32-bit words of abs(n) */
    unsigned long long n = seed < 0 ? (unsigned long long)(-(seed + 1)) + 1u : (unsigned long long)seed;
    uint32_t key[2] = {(uint32_t)(n & 0xffffffffu), (uint32_t)(n >> 32)};
    int length = key[1] ? 2 : 1;
    init_genrand(r, 19650218u);
    int i = 1, j = 0;
    for (int k = MT_N > length ? MT_N : length; k; k--) {
        r->mt[i] = (r->mt[i] ^ ((r->mt[i - 1] ^ (r->mt[i - 1] >> 30)) * 1664525u)) + key[j] + (uint32_t)j;
        i++;
        j++;
        if (i >= MT_N) {
            r->mt[0] = r->mt[MT_N - 1];
            i = 1;
        }
        if (j >= length)
            j = 0;
    }
    for (int k = MT_N - 1; k; k--) {
        r->mt[i] = (r->mt[i] ^ ((r->mt[i - 1] ^ (r->mt[i - 1] >> 30)) * 1566083941u)) - (uint32_t)i;
        i++;
        if (i >= MT_N) {
            r->mt[0] = r->mt[MT_N - 1];
            i = 1;
        }
    }
    r->mt[0] = 0x80000000u;
    r->index = MT_N;
    r->has_next = 0;
    r->next = 0.0;
}

static uint32_t genrand_uint32(py_random *r)
{
    static const uint32_t mag01[2] = {0x0u, 0x9908b0dfu};
    uint32_t y;
    if (r->index >= MT_N) {
        int k;
        for (k = 0; k < MT_N - MT_M; k++) {
            y = (r->mt[k] & 0x80000000u) | (r->mt[k + 1] & 0x7fffffffu);
            r->mt[k] = r->mt[k + MT_M] ^ (y >> 1) ^ mag01[y & 1u];
        }
        for (; k < MT_N - 1; k++) {
            y = (r->mt[k] & 0x80000000u) | (r->mt[k + 1] & 0x7fffffffu);
            r->mt[k] = r->mt[k + (MT_M - MT_N)] ^ (y >> 1) ^ mag01[y & 1u];
        }
        y = (r->mt[MT_N - 1] & 0x80000000u) | (r->mt[0] & 0x7fffffffu);
        r->mt[MT_N - 1] = r->mt[MT_M - 1] ^ (y >> 1) ^ mag01[y & 1u];
        r->index = 0;
    }
    y = r->mt[r->index++];
    y ^= y >> 11;
    y ^= (y << 7) & 0x9d2c5680u;
    y ^= (y << 15) & 0xefc60000u;
    y ^= y >> 18;
    return y;
}

double py_random_random(py_random *r)
{
    uint32_t a = genrand_uint32(r) >> 5, b = genrand_uint32(r) >> 6;
    return ((double)a * 67108864.0 + (double)b) * (1.0 / 9007199254740992.0);
}

double py_random_gauss(py_random *r)
{
    double z;
    if (r->has_next) {
        z = r->next;
        r->has_next = 0;
    } else {
        double x2pi = py_random_random(r) * (2.0 * PY_PI);
        double g2rad = sqrt(-2.0 * log(1.0 - py_random_random(r)));
        z = cos(x2pi) * g2rad;
        r->next = sin(x2pi) * g2rad;
        r->has_next = 1;
    }
    return 0.0 + z * 1.0;
}
