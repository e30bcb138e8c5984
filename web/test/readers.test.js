// The readers' behaviour that tests/test_web.py does not compare against Python.
import assert from "node:assert/strict";
import fs from "node:fs";
import path from "node:path";
import { test } from "node:test";
import { fileURLToPath } from "node:url";
import { defaultScene, paperParams, parseParamsText } from "../src/index.js";
import { WEAPON_SHOP_SCENE } from "../src/weapon_shop_scene.js";
import { pyFixed, pyG, pyRepr } from "../src/pyfmt.js";

const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), "../..");

test("the packaged scene is the Python package's file", () => {
  assert.equal(WEAPON_SHOP_SCENE, fs.readFileSync(path.join(ROOT, "runtime/weapon_shop_scene.json"), "utf-8"));
  assert.equal(defaultScene().name, "weapon_shop");
});

test("the paper's parameter file reads to the paper's values", () => {
  const doc = parseParamsText(fs.readFileSync(path.join(ROOT, "tests/data/params/paper.json"), "utf-8"), "paper.json");
  assert.deepEqual(JSON.parse(JSON.stringify(doc.params)), JSON.parse(JSON.stringify(paperParams())));
});

test("numbers print as Python prints them", () => {
  assert.equal(pyRepr(1e-5), "1e-05");
  assert.equal(pyRepr(1e16), "1e+16");
  assert.equal(pyRepr(0.1), "0.1");
  assert.equal(pyRepr(100), "100.0");
  assert.equal(pyFixed(0.03125, 4), "0.0312"); // a tie: to even, as "%.4f"
  assert.equal(pyFixed(0.09375, 4), "0.0938");
  assert.equal(pyFixed(-2.5, 0), "-2");
  assert.equal(pyG(1e-5), "1e-05");
  assert.equal(pyG(123456789), "1.23457e+08");
  assert.equal(pyG(3600), "3600");
});
