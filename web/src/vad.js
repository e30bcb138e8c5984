// A voice-activity detector on Web Audio: speech onset in the microphone -> the character's
// speech-onset reflex (``speechStart``), the level while speaking (``speechLevel``: louder
// speech, a quicker reflex) and the end (``speechEnd``). The app's own recogniser calls
// ``recognized(text)`` later, as the Python runtime's sensors do.
//
// Levels are RMS dBFS over 5 ms blocks, measured in an AudioWorklet on the audio thread; the
// noise floor follows the quietest blocks. Onset: a block louder than both the floor plus
// ``onsetAboveFloorDb`` and ``minDbfs``, and the next one too; offset: ``hangoverS`` below
// floor plus ``offsetAboveFloorDb`` (or below ``minDbfs``). Every event carries the audio-clock time of the first
// loud sample (``AudioContext.currentTime`` seconds).

const WORKLET = `
class GazeshareLevel extends AudioWorkletProcessor {
  constructor(options) {
    super();
    const o = options.processorOptions;
    this.block = Math.max(1, Math.round(sampleRate * o.blockS));
    this.o = o;
    this.sum = 0; this.n = 0; this.start = 0;
    this.floor = o.initialFloorDbfs; this.speaking = false; this.loud = 0; this.quietS = 0;
    this.firstLoudT = 0; this.lastLevelT = -1;
  }
  process(inputs) {
    const ch = inputs[0] && inputs[0][0];
    if (!ch) return true;
    for (let i = 0; i < ch.length; i++) {
      if (this.n === 0) this.start = (currentFrame + i) / sampleRate;
      this.sum += ch[i] * ch[i];
      if (++this.n === this.block) this.blockDone();
    }
    return true;
  }
  blockDone() {
    const o = this.o;
    const db = 10 * Math.log10(this.sum / this.n + 1e-20);
    const t = this.start;
    this.sum = 0; this.n = 0;
    // the floor falls at once to a quieter block and rises slowly; below lowestFloorDbfs is
    // digital silence (a stream's first blocks), not the room's noise
    this.floor = Math.max(o.lowestFloorDbfs, db < this.floor ? db : this.floor + o.floorRiseDbPerS * o.blockS);
    const above = db - this.floor;
    if (!this.speaking) {
      if (above >= o.onsetAboveFloorDb && db >= o.minDbfs) {
        if (this.loud === 0) this.firstLoudT = t;
        this.loud += 1;
        if (this.loud >= o.onsetBlocks) {
          this.speaking = true; this.quietS = 0; this.lastLevelT = t;
          this.port.postMessage({ type: "onset", dbfs: db, time: this.firstLoudT, floor: this.floor });
        }
      } else this.loud = 0;
      return;
    }
    if (above < o.offsetAboveFloorDb || db < o.minDbfs) {
      this.quietS += o.blockS;
      if (this.quietS >= o.hangoverS) {
        this.speaking = false; this.loud = 0;
        this.port.postMessage({ type: "offset", dbfs: db, time: t });
      }
    } else {
      this.quietS = 0;
      if (t - this.lastLevelT >= o.levelEveryS) {
        this.lastLevelT = t;
        this.port.postMessage({ type: "level", dbfs: db, time: t });
      }
    }
  }
}
registerProcessor("gazeshare-level", GazeshareLevel);
`;

export const VAD_DEFAULTS = Object.freeze({
  blockS: 0.005, onsetBlocks: 2, onsetAboveFloorDb: 15, offsetAboveFloorDb: 8, minDbfs: -50,
  hangoverS: 0.3, levelEveryS: 0.05, floorRiseDbPerS: 3, initialFloorDbfs: -60, lowestFloorDbfs: -90,
});

/**
 * Listen to ``stream`` (a MediaStream, e.g. from getUserMedia) and drive ``character``
 * (a {@link Character}, or anything with speechStart/speechLevel/speechEnd). Returns
 * ``{context, stop()}``. ``onEvent(event)`` sees every onset/level/offset event.
 * @param {MediaStream} stream
 * @param {{speechStart(dbfs: number): void, speechLevel(dbfs: number): void, speechEnd(dbfs: number): void}} character
 * @param {object} [options] ``context`` (an AudioContext), ``onEvent``, and VAD_DEFAULTS' keys
 * @returns {Promise<{context: AudioContext, stop(): void}>}
 */
export async function startVoiceActivity(stream, character, { context = null, onEvent = null, ...options } = {}) {
  const ctx = context ?? new AudioContext();
  const url = URL.createObjectURL(new Blob([WORKLET], { type: "application/javascript" }));
  await ctx.audioWorklet.addModule(url);
  URL.revokeObjectURL(url);
  const source = ctx.createMediaStreamSource(stream);
  const node = new AudioWorkletNode(ctx, "gazeshare-level", {
    numberOfInputs: 1, numberOfOutputs: 0, processorOptions: { ...VAD_DEFAULTS, ...options },
  });
  node.port.onmessage = ({ data }) => {
    if (data.type === "onset") character.speechStart(data.dbfs);
    else if (data.type === "level") character.speechLevel(data.dbfs);
    else character.speechEnd(data.dbfs);
    if (onEvent) onEvent(data);
  };
  source.connect(node);
  if (ctx.state === "suspended") await ctx.resume();
  return {
    context: ctx,
    stop() {
      source.disconnect();
      node.port.onmessage = null;
      for (const track of stream.getTracks()) track.stop();
    },
  };
}
