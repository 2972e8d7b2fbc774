// The estimator's warnings and states in words a clinician reads first; the full text stays below.

const RULES = [
  [/uncertainty band is the filter's own/i, 'Wider uncertainty band', 'This recording is outside what the band was calibrated on (quiet standing at the start, a standing knee, sensors that do not vibrate), so the wider, conservative band is shown.'],
  [/vibrates? on (its|their) segments?/i, 'Sensor vibrating on its strap', 'A sensor rattled on its segment (a loose strap), so the signals were smoothed to what a knee does; strap it tighter for the next recording.'],
  [/disagree more than in any recording/i, 'Uncertainty band may be too narrow', 'The two sensors fit the knee model worse than any recording the band was calibrated on, so the real error may be larger than the band.'],
  [/no quiet standing/i, 'No quiet standing at the start', 'Angles are relative to the quietest moment, not to upright standing.'],
  [/do not move like the two sides of a knee/i, 'Sensors may be misplaced', 'Check that one sensor is on the thigh and one on the shank of the same leg and that neither slipped. The angles are not reliable.'],
  [/knee axis was vertical/i, 'Not a standing knee', 'Only the flexion angle is meaningful in this recording.'],
  [/bent only/i, 'Little knee bending', 'Varus/valgus and rotation are less reliable when the knee hardly bends.'],
  [/saturated/i, 'Sensor out of range', 'During the fastest movements a sensor hit its limit; angles there may be wrong.'],
  [/interpolated|time gap/i, 'Dropped samples filled in', 'A few short gaps in the recording were bridged.'],
];

export function clinicianWarning(text) {
  for (const [re, title, meaning] of RULES) if (re.test(text)) return { title, meaning, detail: text };
  return { title: 'Note', meaning: '', detail: text };
}

export const STATUS_WORDS = {
  queued: 'Waiting for analysis',
  running: 'Analysing',
  done: 'Analysed',
  failed: 'Analysis failed',
};

export const TASK_WORDS = { lunge: 'Lunge', squat: 'Squat', gait: 'Walking', other: 'Other' };
export const ANGLE_WORDS = {
  flexion: { title: 'Flexion / extension', axis: 'flex + / ext −, °' },
  varus: { title: 'Varus / valgus', axis: 'varus + / valgus −, °' },
  internal_rotation: { title: 'Internal / external rotation', axis: 'int + / ext −, °' },
};

export const METRIC_WORDS = {
  peak_flexion_deg: 'Peak flexion °',
  flexion_rom_deg: 'Flexion ROM °',
  varus_rom_deg: 'Varus/valgus ROM °',
  internal_rotation_rom_deg: 'Rotation ROM °',
  varus_at_peak_flexion_deg: 'Varus at peak flexion °',
  internal_rotation_at_peak_flexion_deg: 'Rotation at peak flexion °',
  duration_s: 'Duration s',
};
