'use strict';
// The oref0 bridge: one Node process per closed-loop run, JSON lines in on stdin, JSON lines out on
// stdout, one answer per request, in order. Every number oref0 decides is computed by oref0's own
// code (lib/profile, lib/iob, lib/meal, lib/glucose-get-last, lib/determine-basal); this file only
// moves data in and out and fixes the clock.
//
// Usage: node bridge.js OREF0_DIR   (OREF0_DIR: the installed npm package, node_modules/oref0)
//
// Requests (one JSON object per line, answered with the same "id"):
//   {"op": "init", "inputs": {...lib/profile inputs...}, "now_ms": T}  -> {"profile": {...}}
//   {"op": "step", "now_ms": T, "glucose": [...], "history": [...], "carbs": [...],
//    "currenttemp": {...}, "microBolusAllowed": bool, "iob_from_ms": T0} -> the decision (see step())
//   {"op": "determine", "args": [...], "now_ms": T}   determine-basal called with these arguments
//                                        as given (the string "tempBasalFunctions" stands for oref0's
//                                        own, null for an argument left out), the clock at T
//   {"op": "ping"}                                     -> {"pong": true, "node": "24.19.0"}
// Errors are answers too: {"id": ..., "error": "message"}.

const path = require('path');
const readline = require('readline');

const OREF0 = process.argv[2];
if (!OREF0) {
    process.stderr.write('usage: node bridge.js OREF0_DIR\n');
    process.exit(2);
}
const OREF0_PREFIX = path.resolve(OREF0) + path.sep;

// Simulated time. oref0 reads the clock with `new Date()` and `Date.now()` (lib/profile's
// schedules, determine-basal's deliverAt when no currentTime is given, moment's now): every such
// read must see the simulated instant of the request, never the machine's clock. Dates built from
// a value are untouched. Installed before oref0 is loaded, so every module sees it.
let simNowMs = 0;
const RealDate = Date;
// A plain function, not a subclass: a subclass constructor costs oref0 more than a tenth of its time.
// It hands back real Dates; sharing the prototype keeps `x instanceof Date` true for them.
function SimDate(a, b, c, d, e, f, g) {
    if (!new.target) {
        return new RealDate(simNowMs).toString();
    }
    switch (arguments.length) {
    case 0:
        return new RealDate(simNowMs);
    case 1:
        return new RealDate(a);
    default:
        return new RealDate(a, b, c === undefined ? 1 : c, d || 0, e || 0, f || 0, g || 0);
    }
}
SimDate.prototype = RealDate.prototype;
SimDate.now = function () {
    return simNowMs;
};
SimDate.parse = RealDate.parse;
SimDate.UTC = RealDate.UTC;
global.Date = SimDate;

// oref0 explains itself on console.error, several dozen lines per call; that log is not part of
// the answer (the reason string is), and writing it costs more than the decision. Errors of Node
// itself still reach stderr, which the Python side drains.
const quiet = process.env.OREF0_BRIDGE_LOG !== '1';
if (quiet) {
    console.error = function () {};
    console.log = function () {};
    // determine-basal and lib/iob also write to process.stderr directly; Node's own fatal errors
    // bypass this function and still reach stderr
    process.stderr.write = function () {
        return true;
    };
}

const generateProfile = require(path.join(OREF0, 'lib/profile'));
const getIob = require(path.join(OREF0, 'lib/iob'));
const getMeal = require(path.join(OREF0, 'lib/meal'));
const getLastGlucose = require(path.join(OREF0, 'lib/glucose-get-last'));
const determineBasal = require(path.join(OREF0, 'lib/determine-basal/determine-basal'));
const tempBasalFunctions = require(path.join(OREF0, 'lib/basal-set-temp'));

let profile = null;

function clone(x) {
    return JSON.parse(JSON.stringify(x));
}

function init(req) {
    simNowMs = req.now_ms || 0;
    const built = generateProfile({}, clone(req.inputs));
    if (built === -1 || typeof built !== 'object') {
        throw new Error('lib/profile refused the inputs');
    }
    profile = built;
    return {profile: profile};
}

function ms(t0) {
    return Number(process.hrtime.bigint() - t0) / 1e6;
}

// lib/iob needs only the records that end after iob_from_ms (now - DIA: older insulin has no
// effect now or later); lib/meal gets the whole history sent (it needs the insulin activity at each
// reading since the oldest meal). Without iob_from_ms both get everything.
function iobHistory(req) {
    if (typeof req.iob_from_ms !== 'number') {
        return req.history;
    }
    return req.history.filter(function (h) {
        const start = typeof h.timestamp === 'number' ? h.timestamp : Date.parse(h.timestamp);
        return start + (h.duration || 0) * 60000 >= req.iob_from_ms;
    });
}

function step(req) {
    if (profile === null) {
        throw new Error('step before init');
    }
    simNowMs = req.now_ms;
    const clock = new Date(req.now_ms).toISOString();
    const t0 = process.hrtime.bigint();
    // lib/glucose-get-last averages readings in place: give it its own copy
    const glucoseStatus = getLastGlucose(clone(req.glucose));
    const t1 = process.hrtime.bigint();
    // lib/profile's object is shared by every call; lib/meal's carb absorption writes
    // current_basal into it, so each call works on a copy
    const prof = clone(profile);
    const iobArray = getIob({history: iobHistory(req), profile: prof, clock: clock});
    const t2 = process.hrtime.bigint();
    const meal = getMeal({
        history: req.history, profile: prof, basalprofile: prof.basalprofile, clock: clock,
        carbs: req.carbs, glucose: req.glucose,
    });
    const t3 = process.hrtime.bigint();
    const autosens = {ratio: 1.0};
    const rT = determineBasal(glucoseStatus, req.currenttemp, iobArray, prof, autosens, meal,
        tempBasalFunctions, req.microBolusAllowed === true, undefined, new Date(req.now_ms));
    const t4 = process.hrtime.bigint();
    return {
        rate: rT.rate, duration: rT.duration, units: rT.units, reason: rT.reason,
        error: rT.error, eventualBG: rT.eventualBG, IOB: iobArray[0].iob, COB: meal.mealCOB,
        glucose_status: glucoseStatus,
        ms: {glucose: Number(t1 - t0) / 1e6, iob: Number(t2 - t1) / 1e6, meal: Number(t3 - t2) / 1e6,
            determine: Number(t4 - t3) / 1e6},
    };
}

function determine(req) {
    if (typeof req.now_ms === 'number') {
        simNowMs = req.now_ms;
    }
    const args = req.args.map(function (a) {
        if (a === 'tempBasalFunctions') {
            return tempBasalFunctions;
        }
        // JSON has no undefined: null stands for an argument left out
        return a === null ? undefined : a;
    });
    const rT = determineBasal.apply(null, args);
    return {rate: rT.rate, duration: rT.duration, units: rT.units, reason: rT.reason, error: rT.error};
}

const OPS = {init: init, step: step, determine: determine, ping: function () {
    return {pong: true, node: process.versions.node};
}};

function answer(line) {
    let req;
    try {
        req = JSON.parse(line);
    } catch (e) {
        return {id: null, error: 'not JSON: ' + e.message};
    }
    const op = OPS[req.op];
    if (op === undefined) {
        return {id: req.id, error: 'unknown op ' + JSON.stringify(req.op)};
    }
    const t0 = process.hrtime.bigint();
    try {
        const out = op(req);
        out.id = req.id;
        out.server_ms = ms(t0);
        return out;
    } catch (e) {
        // the message and its first stack line, with oref0's folder written as "oref0/": the answer,
        // and the trace that records it, must not depend on where the checkout is
        const text = String(e && e.stack ? e.stack.split('\n').slice(0, 2).join(' ') : e);
        return {id: req.id, error: text.split(OREF0_PREFIX).join('oref0/')};
    }
}

const rl = readline.createInterface({input: process.stdin, terminal: false});
rl.on('line', function (line) {
    if (line.trim() === '') {
        return;
    }
    process.stdout.write(JSON.stringify(answer(line)) + '\n');
});
rl.on('close', function () {
    process.exit(0);
});
