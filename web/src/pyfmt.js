// Number formatting exactly as Python prints it, so that messages and trace files match
// the Python runtime byte for byte: repr(float), "%g", "%.Nf".

/** Python's repr(float): the shortest round-trip digits, scientific below 1e-4 and from 1e16. */
export function pyRepr(x) {
  if (Number.isNaN(x)) return "nan";
  if (x === Infinity) return "inf";
  if (x === -Infinity) return "-inf";
  if (x === 0) return Object.is(x, -0) ? "-0.0" : "0.0";
  const [mant, expText] = x.toExponential().split("e");
  const exp = Number(expText);
  const neg = mant.startsWith("-");
  const digits = mant.replace("-", "").replace(".", "");
  let out;
  if (exp < -4 || exp >= 16) {
    const m = digits.length > 1 ? `${digits[0]}.${digits.slice(1)}` : digits;
    out = `${m}e${exp < 0 ? "-" : "+"}${String(Math.abs(exp)).padStart(2, "0")}`;
  } else if (exp < 0) {
    out = `0.${"0".repeat(-exp - 1)}${digits}`;
  } else if (digits.length <= exp + 1) {
    out = `${digits}${"0".repeat(exp + 1 - digits.length)}.0`;
  } else {
    out = `${digits.slice(0, exp + 1)}.${digits.slice(exp + 1)}`;
  }
  return neg ? `-${out}` : out;
}

/** Python's str() of a JSON number: ints as integers, floats as repr. */
export function pyNum(x, isInt) {
  return isInt ? String(typeof x === "bigint" ? x : BigInt(Math.trunc(x))) : pyRepr(x);
}

/** Python's "%.{d}f" (correct rounding, ties to even on the exact binary value). */
export function pyFixed(x, d) {
  if (!Number.isFinite(x)) return Number.isNaN(x) ? "nan" : x > 0 ? "inf" : "-inf";
  const neg = x < 0 || Object.is(x, -0);
  const a = Math.abs(x);
  // exact decimal, but ties go away from zero (and 1e21 up is written in exponent form)
  let s = a >= 1e21 ? `${BigInt(a)}${d ? "." + "0".repeat(d) : ""}` : a.toFixed(d);
  // a tie at d decimals is a = j / 2^(d+1) with j odd (see the note in docs/web.md)
  const j = a * 2 ** (d + 1);
  if (Number.isInteger(j) && j % 2 === 1 && j < 2 ** 53) {
    const scaled = a * 10 ** d; // n + 0.5, exact here
    let n = Math.floor(scaled);
    if (n % 2 === 1) n += 1;
    const t = String(n).padStart(d + 1, "0");
    s = d ? `${t.slice(0, t.length - d)}.${t.slice(t.length - d)}` : t;
  }
  return neg ? `-${s}` : s;
}

/** Python's "%g" / "{:g}" with ``p`` significant digits (default 6). */
export function pyG(x, p = 6) {
  if (Number.isNaN(x)) return "nan";
  if (!Number.isFinite(x)) return x > 0 ? "inf" : "-inf";
  if (x === 0) return Object.is(x, -0) ? "-0" : "0";
  const e = Number(x.toExponential(p - 1).split("e")[1]);
  if (e < -4 || e >= p) {
    let [m, ex] = x.toExponential(p - 1).split("e");
    if (m.includes(".")) m = m.replace(/\.?0+$/, "");
    const n = Number(ex);
    return `${m}e${n < 0 ? "-" : "+"}${String(Math.abs(n)).padStart(2, "0")}`;
  }
  let s = pyFixed(x, Math.max(p - 1 - e, 0));
  if (s.includes(".")) s = s.replace(/\.?0+$/, "");
  return s;
}
